"""The submerged-only episodes: no surface window, the plan over the underwater link from t=0 (issue 23)."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.mission.benchmark import EpisodeSpec, episode_inputs, main
from services.mission.cli import mission_parser


def test_an_episode_submerged_closes_every_window_and_names_the_modem(tmp_path: Path) -> None:
    spec = EpisodeSpec("case_study", 0.5, seed=1000, link="submerged:acoustic_fsk80")
    assert spec.link_options == ("acoustic_fsk80", "never")
    assert (
        spec.key.endswith("|submerged:acoustic_fsk80")
        and spec.key != EpisodeSpec("case_study", 0.5, seed=1000).key
    )
    opts, sets, _ = episode_inputs(spec, tmp_path)
    assert opts.surfacing == "never" and opts.link == "acoustic_fsk80"
    assert (
        'surfacing="never"' in sets["link_emu"] and 'underwater_profile="acoustic_fsk80"' in sets["link_emu"]
    )
    _, plain, _ = episode_inputs(EpisodeSpec("case_study", 0.5, seed=1000), tmp_path)
    assert not any(s.startswith(("surfacing", "underwater_profile")) for s in plain["link_emu"])
    assert EpisodeSpec("case_study", 0.5, link="submerged").link_options == ("", "never")  # the stack's modem


def test_a_bad_link_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ValueError, match="submerged"):
        _ = EpisodeSpec("case_study", 0.5, link="surfaced").link_options
    assert main(["--fixed", "--brains", "dbm", "--link", "surfaced", "--out", str(tmp_path)]) == 2
    assert "--link" in capsys.readouterr().err


def test_uvla_mission_submerged() -> None:
    assert mission_parser().parse_args(["go", "--submerged"]).submerged
    assert not mission_parser().parse_args(["go"]).submerged
