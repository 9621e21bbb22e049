"""Visibility figures: the largest range at which each object kind stands out of the water, per NTU.

`visibility_range_m_<kind>_<ntu>ntu` (Weber contrast >= 0.02 on the rendered frame; the measure
and the renderer's NTU -> attenuation relation: services/mission/evaluation/visibility.py), the
table and a contact sheet at those ranges in bench/visibility/. The perception oracle of the
success benchmark reads the same ranges (services/mission/evaluation/visibility_ranges.json).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from bench.common import record
from services.mission.evaluation import visibility as v

HERE = Path(__file__).resolve().parent


def main() -> None:
    t0 = time.perf_counter()
    ranges = v.measure()
    wall_s = time.perf_counter() - t0
    out = HERE / "visibility"
    out.mkdir(exist_ok=True)
    (out / "table.md").write_text(v.markdown(ranges, v.WEBER_THRESHOLD))
    v.contact_sheet(ranges, out / "contact_sheet.png")
    committed = v.load_table()
    drift = max(abs(committed[k][n] - r) for k, by in ranges.items() for n, r in by.items())
    if drift > 0.05:
        print(
            f"  the oracle's table differs from this measurement by {drift:.2f} m: run `uvla visibility --write-table`"
        )
    (out / "ranges.json").write_text(json.dumps(ranges, indent=2) + "\n")
    figures = {v.figure_name(k, float(n)): (r, "m") for k, by in ranges.items() for n, r in by.items()}
    figures["visibility_measure_wall_s"] = (wall_s, "s")
    record(figures)


if __name__ == "__main__":
    main()
