"""Mission text -> typed mission (`shared.mission_spec.MissionSpec`): a small compositional grammar.

Three stages, each small and free of I/O:

1. **Words.** The text is normalised (case, contractions, "1,5 m", "2m", hyphens, arrows and dashes,
   brackets, "w/", numbered lists "1) ... 2) ...") and read as a sequence of lexicon phrases
   (`lexicon.py`, longest first). An unknown word is first tried as a typo (`Speller`: within one or
   two edits of exactly one lexicon word, by `rapidfuzz`, and never when it is a real English word, so
   that 'tow' stays 'tow' and not 'two'), then as a manner adverb ('stealthily'). A word still unknown
   refuses the mission, naming it ("I do not know 'shipwreck'"), unless it sits in a sentence or
   comma clause that says nothing a mission is made of and could be no command ("we are in the test
   tank today"): that clause is set aside, and the note says so. Known words of things the vehicle
   cannot do ('pick up', 'at the same time') refuse it too.
2. **Clauses.** A recursive-descent parser over the phrases' categories. A mission is clauses
   joined by connectives (`and then`, `after that`, `first`, `before`, `once`, `while`, `,` `.`);
   a clause is a verb phrase (go / reach / pass / read / stop / hold / avoid / keep ... from / not
   touch / give ... a wide berth), a question (which / what / where / is there / what colour ...),
   an identification ("the green placard is your destination"), a group to choose from ("of the buoys
   on the left, ..."), or a bare noun phrase ("then the farthest buoy", "the right-most panel, go").
   A noun phrase is

       [quantifier | whichever] [determiner] [group] (ordinal | rank | colour | side)* [kind | one | thing]
           (colour | letter phrase | side phrase | rank phrase | "from the left" | "in the middle"
            | "of the (three) buoys" | relative clause | "in front of you" | "among the others")*

   and noun phrases coordinate ("the red, the yellow and the green buoy") or narrow each other
   ("the buoy - the green one"). Text that fits no rule is refused naming the words where it stopped
   fitting.
3. **Meaning.** Clauses become steps and constraints: elliptic objects ("the middle one") take
   the kind named just before (or just after: "the red, then the blue buoy", or the group chosen
   from), "it / there" the last target (or a question's answer), steps are put in the order they are
   to be done ("but first", "before you ...", "... first and ... second"), a go-to followed by an
   action on the same object is that one action, and the result is checked against what the
   vehicle can do (only gates are passed through, only boards read, a clearance that fits a tank).
"""

from __future__ import annotations

import dataclasses
import functools
import re
import unicodedata
from collections.abc import Callable
from typing import Any, cast

from rapidfuzz import process
from rapidfuzz.distance import OSA

from services.heuristic_vlm import lexicon
from shared.mission_spec import (
    MAX_AVOID,
    MAX_STEPS,
    Action,
    Avoid,
    Colour,
    Kind,
    MissionSpec,
    Rank,
    Side,
    Step,
    TargetRef,
)

MAX_CLEARANCE_M = 10.0  # the library's tanks are 20 m x 16 m: more than this cannot be kept
MAX_WORDS = 120  # a mission is a sentence or three, not a document
_MAX_PHRASE = max(len(p) for p in lexicon.index())
_INDEX = lexicon.index()
_CORRECTABLE = lexicon.correctable_words()
_SIDEMOST: dict[str, Rank] = {"left": "leftmost", "right": "rightmost"}


@dataclasses.dataclass(frozen=True)
class Parse:
    """A parse: the mission, or why not (`refusal`, naming what was not understood)."""

    spec: MissionSpec | None
    refusal: str = ""
    notes: tuple[str, ...] = ()  # how words were read: "'bouy' as 'buoy'"


# --- 1. words --------------------------------------------------------------------------------------

_CONTRACTIONS = (
    (r"\b(do|does|did|is|are|was|were|must|should|could|would|need|have|has)n[o']?t\b", r"\1 not"),
    (r"\bwon'?t\b", "will not"),
    (r"\bcan'?t\b", "can not"),
    (r"\bshan'?t\b", "shall not"),
    (r"\bdont\b", "do not"),
    (r"\b(what|where|which|it|that|there|here|who|how)'s\b", r"\1 is"),
    (r"\blet's\b", "let us"),
    (r"\bi'd\b", "i would"),
    (r"\bi'm\b", "i am"),
    (r"\b(\w+)'ll\b", r"\1 will"),
    (r"\b(\w+)'ve\b", r"\1 have"),
    (r"\b(\w+)'re\b", r"\1 are"),
    (r"\b(\w+)'d\b", r"\1 would"),
    (r"\b(\w+)'s\b", r"\1"),
)
_TOKEN = re.compile(r"\d+(?:\.\d+)?(?:st|nd|rd|th)?|[^\W\d_]+|[.,;:!?&]|[^\s\w.,;:!?&]+")
_SYMBOLS = (
    (r"(?:^|(?<=[\s.;:,]))\(?\d\)\s*", " ; "),  # '1) go ... 2) go ...'
    (r"(?:^|(?<=[.;:!?]))\s*\d[.:]\s+(?=[^\W\d_])", " ; "),  # '1. go ... 2. go ...'
    (r"\s*(?:->|=>|-->|\u2192|\u21d2|\u27f6)\s*", " , "),  # 'pole -> go', 'gate -> buoy'
    (
        r"(?:^|(?<=\s))[-\u2013\u2014]+(?=\s)|\s[\u2013\u2014]|[\u2013\u2014]\s|[()\[\]{}]",
        " , ",
    ),  # dashes, brackets: apposition
    (r"\bw/o\b", " without "),
    (r"\bw/", " with "),
    (r"\bb4\b", " before "),
    (r"#\s*(?=\d)", " number "),
    (r"\s*=+>?\s*", " : "),  # 'target = red buoy'
    (r"(\d)\s*(?:'|\u2032)(?![\w'])", r"\1 ft"),  # 6' (feet)
)


def words(text: str) -> list[str]:
    """Lower-case words, numbers and punctuation marks."""
    t = unicodedata.normalize("NFKC", text).lower()
    t = re.sub(r"[\u2018\u2019\u02bc`\u00b4]", "'", t)
    for pattern, repl in _SYMBOLS:
        t = re.sub(pattern, repl, t)
    for pattern, repl in _CONTRACTIONS:
        t = re.sub(pattern, repl, t)
    t = re.sub(r"(\d),(\d)", r"\1.\2", t)  # 1,5 m: a decimal comma
    t = re.sub(r"(\d)(?!(?:st|nd|rd|th)\b)([^\W\d_])", r"\1 \2", t)  # 2m, 80cm
    t = re.sub(r"[-\u2010-\u2015_/'\"\u201c\u201d()\[\]{}*~]+", " ", t)
    return _TOKEN.findall(t)


@dataclasses.dataclass(frozen=True)
class Tok:
    text: str  # the words it covers (corrected, if a typo was)
    cats: dict[str, Any]  # category -> value
    said: str = ""  # as written, where a typo was corrected

    @property
    def char(self) -> str:
        """A single letter (a board's letter), upper case; '' if this is not one."""
        return (
            self.text.upper() if len(self.text) == 1 and self.text.isascii() and self.text.isalpha() else ""
        )


@functools.cache
def english_words() -> frozenset[str]:
    """The English dictionary of `pyspellchecker` (loaded once, on the first unknown word): a word in it is
    a real word, never a typo of a lexicon word ('tow' is not 'two', 'dive' is not 'drive')."""
    from spellchecker import SpellChecker

    return frozenset(SpellChecker(language="en", distance=1).word_frequency.dictionary)


class Speller:
    """An unknown word -> the lexicon word it is a typo of ('' if none, or if two fit equally).

    Restricted so that words from outside the domain are not pulled into it: the word must not be an
    English word, must be within one edit (two for words of seven letters or more, the first letter kept)
    of a word of `lexicon.CORRECTABLE`, and the nearest such word must be the only one at that distance
    (or the ties must all mean the same thing). Edits are OSA (Damerau) edits, by `rapidfuzz`."""

    def __init__(self, vocabulary: frozenset[str], index: dict[tuple[str, ...], dict[str, Any]]) -> None:
        self.vocab = sorted(vocabulary)
        self.index = index
        self.cache: dict[str, str] = {}

    def __call__(self, word: str) -> str:
        if word not in self.cache:
            self.cache[word] = self._correct(word)
        return self.cache[word]

    def _correct(self, w: str) -> str:
        if len(w) < lexicon.MIN_CORRECTABLE or not w.isascii() or not w.isalpha():
            return ""
        max_d = 1 if len(w) <= 6 else 2
        hits = [
            (c, int(d))
            for c, d, _ in process.extract(w, self.vocab, scorer=OSA.distance, score_cutoff=max_d, limit=None)
        ]
        hits = [(c, d) for c, d in hits if d <= 1 or c[0] == w[0]]
        if not hits or w in english_words():
            return ""
        best = min(d for _, d in hits)
        cands = [c for c, d in hits if d == best]
        if len({repr(sorted(self.index[(c,)].items())) for c in cands}) > 1:
            # typos keep a word's first and last letters and its length, most of the time
            def fit(c: str) -> tuple[bool, bool, int]:
                return c[0] != w[0], c[-1] != w[-1], abs(len(c) - len(w))

            cands.sort(key=fit)
            if fit(cands[0]) == fit(cands[1]):
                return ""
        return cands[0]


def _manner_adverb(w: str) -> bool:
    """'gently', 'steadily', 'cautiously': an English adverb made of an English adjective + -ly."""
    if len(w) < 6 or not w.endswith("ly") or not w.isascii() or w not in english_words():
        return False
    stems = (w[:-2], w[:-1] + "e", w[:-3] + "y", w[:-2] + "e")
    return any(len(stem) >= 4 and stem in english_words() for stem in stems)


@dataclasses.dataclass(frozen=True)
class Vocabulary:
    """The phrases the lexer knows, and the words a typo may be corrected to."""

    index: dict[tuple[str, ...], dict[str, Any]]
    correctable: frozenset[str]

    @classmethod
    def default(cls) -> Vocabulary:
        return _DEFAULT_VOCAB

    @functools.cached_property
    def speller(self) -> Speller:
        return Speller(self.correctable, self.index)


_DEFAULT_VOCAB = Vocabulary(_INDEX, frozenset(_CORRECTABLE))
# An optional second reader of unknown words (the sentence encoder): word -> a lexicon word, a
# similarity, or ("", 0.0) when nothing is close enough.
Resolver = Callable[[str], tuple[str, float]]


def lex(
    ws: list[str],
    vocab: Vocabulary = _DEFAULT_VOCAB,
    resolve: Resolver | None = None,
) -> tuple[list[Tok], list[str], list[str]]:
    """(phrases, unknown words, notes on corrected words)."""
    index = vocab.index
    toks: list[Tok] = []
    unknown: list[str] = []
    notes: list[str] = []
    i = 0
    # Typos first, word by word, so that a corrected word can be part of a phrase ('stay awya from').
    fixed_ws: list[str] = []
    said: dict[int, str] = {}
    for j, w in enumerate(ws):
        if (w,) not in index and not re.fullmatch(r"\d+(?:\.\d+)?", w) and not (len(w) == 1 and w.isalpha()):
            fixed = vocab.speller(w)
            if fixed:
                said[j] = w
                notes.append(f"'{w}' as '{fixed}'")
                w = fixed
        fixed_ws.append(w)
    ws = fixed_ws
    while i < len(ws):
        for n in range(min(_MAX_PHRASE, len(ws) - i), 0, -1):
            cats = index.get(tuple(ws[i : i + n]))
            if cats is not None:
                typed = [said.get(k, ws[k]) for k in range(i, i + n)]
                text = " ".join(ws[i : i + n])
                toks.append(Tok(text, dict(cats), said=" ".join(typed) if " ".join(typed) != text else ""))
                i += n
                break
        else:
            w = ws[i]
            if re.fullmatch(r"\d+(?:\.\d+)?", w):
                toks.append(Tok(w, {"NUMBER": float(w)}))
            elif len(w) == 1 and w.isascii() and w.isalpha():
                toks.append(Tok(w, {"CHAR": w.upper()}))
            elif _manner_adverb(w):
                toks.append(Tok(w, {"ADV": ""}))
                notes.append(f"'{w}' as a manner word")
            elif resolve is not None and w.isalpha() and (near := resolve(w))[0] and (near[0],) in index:
                toks.append(Tok(near[0], dict(index[(near[0],)]), said=w))
                notes.append(f"'{w}' as '{near[0]}' (encoder, {near[1]:.2f})")
            else:
                unknown.append(w)
                toks.append(Tok(w, {"UNKNOWN": w}))
            i += 1
    # "go 2 the buoy n avoid ...": 'n' is 'and' unless it is a board's letter.
    letter_before = {"MARKED", "LETTER_NOUN", "INDEF", "DET", "REL"}
    verbs = {"GO", "REACH", "READ", "TELL", "PASS", "TAKE", "AVOID", "NEG", "KEEP", "STOP", "HOLD"}
    for j, t in enumerate(toks):
        board = j > 0 and toks[j - 1].cats.get("KIND", ("",))[0] == "board"
        verb_next = j + 1 < len(toks) and bool(toks[j + 1].cats.keys() & verbs)  # 'the red sign n read it'
        if (
            t.text == "n"
            and j > 0
            and (verb_next or not board)
            and not (toks[j - 1].cats.keys() & letter_before)
        ):
            toks[j] = Tok("n", {"AND": "and"})
    # "go 2 the buoy": a 2 (or a 4) between a verb and an object is 'to' ('for').
    noun_start = {"DET", "INDEF", "QUANT", "COLOUR", "KIND", "RANK"}
    for j, t in enumerate(toks):
        if (
            t.text in ("2", "4")
            and 0 < j < len(toks) - 1
            and toks[j + 1].cats.keys() & noun_start
            and not (toks[j + 1].cats.keys() & {"UNIT"})
        ):
            if toks[j - 1].cats.keys() & {"GO", "REACH", "STOP", "HOLD", "KEEP", "ADV"}:
                toks[j] = Tok("to", {"TO": "to"})
    # "Right, go to ...": a discourse word opening a sentence, not a side.
    for j, t in enumerate(toks):
        starts = j == 0 or (toks[j - 1].cats.keys() & {"PUNCT"} and toks[j - 1].cats["PUNCT"] in ".!?;:")
        if (
            starts
            and t.text in ("right", "left")
            and j + 1 < len(toks)
            and toks[j + 1].cats.get("PUNCT") in (",", "!")
        ):
            if t.text == "right":
                toks[j] = Tok(t.text, {"FILLER": ""})
    return toks, unknown, notes


# --- 2. clauses --------------------------------------------------------------------------------------


@dataclasses.dataclass
class NP:
    """A noun phrase as said; `resolve` turns it into a TargetRef."""

    start: int
    kind: str = ""
    plural: bool = False
    colour: str = ""
    letter: str = ""
    rank: str = ""
    ordinal: int = 0
    side: str = ""
    side_to: bool = False  # "furthest to the left": a rank
    from_side: str = ""  # "second from the left"
    quant: bool = False
    indefinite: bool = False
    pronoun: bool = False
    one: bool = False  # "the middle one": its kind is the one named before
    other: bool = False
    seq: int = 0  # 'the buoy first and the post second': the order said after it
    end: int = 0


@dataclasses.dataclass
class Event:
    what: str  # step | avoid | ask
    np: NP | None  # None: 'it' (the last target), for "read the letter"
    action: str = ""  # "" for a bare noun phrase: the previous step's action
    clearance_m: float = 0.0


@dataclasses.dataclass
class Clause:
    events: list[Event]
    tag: str  # "" | then | first | before | after | while
    initial: bool  # first in its sentence


class Fail(Exception):
    def __init__(self, at: int, reason: str = "") -> None:
        super().__init__(reason)
        self.at = at
        self.reason = reason


_AFTER_ARTICLE = {
    "KIND",
    "COLOUR",
    "RANK",
    "ORDINAL",
    "SIDE",
    "LETTER_NOUN",
    "CHAR",
    "ONE",
    "UNIT",
    "NUMBER",
    "BERTH",
    "OTHER",
}
_RELATIONS = frozenset(
    {
        "next to",
        "beside",
        "near",
        "close to",
        "by",
        "alongside",
        "in front of",
        "behind",
        "near to",
        "right next to",
        "adjacent to",
        "against",
        "opposite",
        "facing",
        "up against",
    }
)
_SEQ_WORDS = {
    "first": 1,
    "firstly": 1,
    "second": 2,
    "secondly": 2,
    "third": 3,
    "thirdly": 3,
    "fourth": 4,
    "last": 9,
    "next": 5,
}
_NP_START = {"DET", "INDEF", "QUANT", "ORDINAL", "RANK", "COLOUR", "SIDE", "KIND", "ONE", "OTHER", "PRON"}


class Parser:
    """Recursive descent over the phrases' categories; `i` is the next phrase."""

    def __init__(self, toks: list[Tok]) -> None:
        self.t = toks
        self.i = 0
        self.notes: list[str] = []  # what was read but adds nothing to the typed mission

    # -- helpers
    def has(self, cat: str, k: int = 0) -> bool:
        j = self.i + k
        return j < len(self.t) and cat in self.t[j].cats

    def val(self, cat: str, k: int = 0) -> Any:
        return self.t[self.i + k].cats[cat]

    def text(self, k: int = 0) -> str:
        j = self.i + k
        return self.t[j].text if j < len(self.t) else ""

    def eat(self, cat: str) -> bool:
        if self.has(cat):
            self.i += 1
            return True
        return False

    def eat_text(self, *texts: str) -> bool:
        if self.text() in texts:
            self.i += 1
            return True
        return False

    def end(self) -> bool:
        return self.i >= len(self.t)

    def skip(self, *cats: str) -> None:
        while any(self.has(c) for c in cats):
            self.i += 1

    def punct(self, *marks: str) -> bool:
        return self.has("PUNCT") and self.val("PUNCT") in marks

    def attempt(self, f: Callable[[], Any]) -> Any:
        """f(), or None with nothing consumed if it fails."""
        s = self.i
        try:
            r = f()
        except Fail as e:
            if e.reason:  # a definite refusal, not a rule that did not fit
                raise
            r = None
        if r is None:
            self.i = s
        return r

    def fail(self, reason: str = "") -> Fail:
        return Fail(self.i, reason)

    # -- a mission: clauses and connectives
    def mission(self) -> list[Clause]:
        out: list[Clause] = []
        initial = True
        while True:
            tag = ""
            while not self.end():
                if self.punct(".", "!", "?"):
                    initial, tag = True, ""
                elif self.has("PUNCT") or self.has("AND") or self.has("BUT") or self.only("FILLER"):
                    pass
                elif self.has("SEQ"):
                    tag = "then"
                elif self.has("FIRST") and not self._np_follows(1):
                    tag = "first"
                elif self.has("BEFORE"):
                    tag = "before"
                elif self.has("AFTER"):
                    tag = "after"
                elif self.has("WHILE"):
                    tag = "while" if tag == "" else tag
                else:
                    break
                self.i += 1
            if self.end():
                return out
            events = self.clause()
            if (
                self.has("FIRST")
                and self.text() in ("first", "firstly", "first of all")
                and self._boundary(1)
            ):
                self.i += 1  # 'go to the buoy, but go through the gate first'
                tag = "first"
            steps = [e for e in events if e.what == "step"]
            if len(steps) == 1 and steps[0].np is not None and steps[0].np.seq == 1 and not initial:
                tag = "first"  # '..., but the gate first'
            out.append(Clause(events, tag, initial))
            initial = False

    def _boundary(self, k: int = 0) -> bool:
        """The end of a clause: the end, punctuation, 'and', 'but', 'then'."""
        j = self.i + k
        return j >= len(self.t) or bool(self.t[j].cats.keys() & {"PUNCT", "AND", "BUT", "SEQ", "CLOSE"})

    def only(self, cat: str) -> bool:
        return self.has(cat) and len(self.t[self.i].cats) == 1

    def _np_follows(self, k: int) -> bool:
        """'first' before a noun ('the first buoy' is an ordinal, 'first, go' a connective)."""
        return self.has("KIND", k) or self.has("ONE", k)

    def clause(self) -> list[Event]:
        start = self.i
        self.skip("INFINITIVE", "FILLER")
        if not self.end() and self.t[self.i].char and self.has("AUX", 1) and self.has("GOAL_PRED", 2):
            n = NP(self.i, kind="board", letter=self.t[self.i].char)  # 'U is the letter you want'
            self.i += 3
            return [Event("ask", n, "go_to")]
        if self.has("SELF") and not self.has("PRON"):  # "you go to ...", "the vehicle should go ..."
            self.i += 1
            if self.has("AUX") and (self.has("INFINITIVE", 1) or self.has_verb(1)):
                self.i += 1  # 'you are gonna go', 'you are going to'
            self.skip("INFINITIVE", "FILLER", "ADV")
        self._skip_manner()
        if self.i > start and self._boundary():  # ', gently.', 'and quickly'
            return []
        if (
            self.has("AHEAD")
            and self.text().startswith(("you ", "u "))
            and self.text().endswith(("find", "see", "spot"))
            and self._starts_np_at(1)
        ):  # 'then you will find the buoy on the far right'
            self.i += 1
            return self._steps("go_to", self.need_np_list())
        if self.text() == "been" and (self.has("THROUGH", 1) or self.has("TO", 1)):
            self.i += 1  # 'after you have been through the tunnel'
        if self.has("IF_ABSENT") or (self.has("TELL") and self._report_then_if_absent()):
            return self.absent_clause()
        if self.has("WH") and self.val("WH") == "colour":  # 'what colour is the leftmost buoy?'
            self.i += 1
            self.skip("AUX")
            return [Event("ask", self.need_np(), "go_to")]
        if self.has("GO") and (self.has_verb(1) or (self.has("AND", 1) and self.has_verb(2))):
            self.i += 1  # 'go read the sign', 'go and see what letter ...': the second verb says it
            self.eat("AND")
        if self.has("AMONG") or self.has("OF") or self.has("FROM") or self.text().startswith("of "):
            r = self.attempt(self.frame_clause)
            if r is not None:
                return cast(list[Event], r)
        if self.text() in ("with", "keeping", "leaving", "maintaining", "allowing", "staying"):
            r = self.attempt(self.with_distance_clause)
            if r is not None:
                return cast(list[Event], r)
        order: tuple[tuple[str, Callable[[], list[Event] | None]], ...] = (
            ("LETTER_NOUN", self.letter_clause),
            ("DISTANCE_NOUN", self.distance_clause),
            ("NEG", self.neg_clause),
            ("AVOID", self.avoid_clause),
            ("GIVE", self.give_clause),
            ("WAY_TO", self.way_to_clause),
            ("KEEP", self.keep_clause),
            ("TARGET", self.target_clause),
            ("WH", self.question),
            ("AUX", self.is_there_question),
            ("READ", self.read_clause),
            ("TELL", self.tell_clause),
            ("BRING", self.bring_clause),
            ("STOP", self.stop_clause),
            ("HOLD", self.stop_clause),
            ("PASS", self.pass_clause),
            ("TAKE", self.pass_clause),
            ("GO", self.go_clause),
            ("REACH", self.reach_clause),
            ("THROUGH", self.bare_prep_clause),
            ("TO", self.bare_prep_clause),
            ("AROUND", self.bare_prep_clause),
            ("CLOSE", self.close_clause),
            ("NUMBER", self.distance_clause),
            ("AT_LEAST", self.distance_clause),
            ("INDEF", self.distance_clause),
        )
        for cat, f in order:
            if self.has(cat):
                r = self.attempt(f)
                if r is not None:
                    return cast(list[Event], r)
        r = self.attempt(self.bare_np_clause)
        if r is not None:
            return cast(list[Event], r)
        raise self.fail()

    _VERBS = ("READ", "TELL", "REACH", "PASS", "TAKE", "STOP", "HOLD", "GO", "AVOID")
    _CLAUSE_START = frozenset(
        {
            "THROUGH",
            "TO",
            "AROUND",
            "GO",
            "REACH",
            "PASS",
            "TAKE",
            "READ",
            "TELL",
            "STOP",
            "HOLD",
            "AVOID",
            "NEG",
            "KEEP",
            "KIND",
            "DET",
            "SEQ",
            "FIRST",
        }
    )

    def has_verb(self, k: int) -> bool:
        return any(self.has(c, k) for c in self._VERBS)

    def _skip_manner(self) -> None:
        """Manner words ('slowly', 'just', 'nice and easy') that open a clause or stand alone."""
        while self.has("ADV") and not (self.t[self.i].cats.keys() & self._CLAUSE_START):
            self.i += 1

    # -- clauses
    def _avoids(self, nps: list[NP], clearance_m: float = 0.0) -> list[Event]:
        if self._tail_all():
            for n in nps:
                n.quant = True
        clearance_m = self._tail_distance(clearance_m)
        return [Event("avoid", n, clearance_m=clearance_m) for n in nps]

    def _tail_all(self) -> bool:
        """'avoid the buoys, all of them'."""
        if self.has("TAIL_ALL") and self._boundary(1):
            self.i += 1
            return True
        if self.punct(",") and self.has("TAIL_ALL", 1) and self._boundary(2):
            self.i += 2
            return True
        return False

    def _tail_distance(self, clearance_m: float) -> float:
        """'avoid the pillar by 2 m', '... with a 1 m margin', '... at a distance of 2 m', '..., 1.5 m at least'."""
        s = self.i
        if self.eat_text("by", "at", "with", "keeping", "leaving", "staying", "maintaining") or self.punct(
            ","
        ):
            if self.punct(","):
                self.i += 1
                self.eat_text("by", "at", "with", "keeping", "leaving", "staying", "maintaining")
            self.eat("DISTANCE_NOUN")
            self.skip("INDEF")
            d = self.distance()
            if d is not None and not self.has("OF"):
                self.skip("CLEAR", "BERTH", "AT_LEAST", "DISTANCE_NOUN")
                return d
        self.i = s
        return clearance_m

    def _distance_from(self) -> float | None:
        """'[a clearance of] [at least] 2 m [away] from', '1 m between you and': the distance, or None."""
        s = self.i
        self.skip("DISTANCE_NOUN")
        if not self.has("UNIT", 1):
            self.skip("INDEF")
        d = self.distance()
        if d is None:
            self.i = s
            return None
        self.skip("DISTANCE_NOUN")
        # 'off', 'away', 'clear' are both a filler and the preposition: keep the last one for 'from'
        while self.has("CLEAR") and not (self.has("OF") and not (self.has("CLEAR", 1) or self.has("OF", 1))):
            self.i += 1
        if not self.eat("OF"):
            self.i = s
            return None
        return d

    def with_distance_clause(self) -> list[Event] | None:
        """'with at least one metre between you and the yellow buoy', 'keeping 2 m from the posts'."""
        self.i += 1
        d = self._distance_from()
        if d is None:
            return None
        return self._avoids(self.need_np_list(), d)

    def frame_clause(self) -> list[Event] | None:
        """'Of the buoys on the left, go to the rightmost': the group the next object is chosen from."""
        self.i += 1
        self.skip("QUANT", "AMONG", "OF", "GROUP")  # 'out of all the', 'of the row of'
        n = self.np()
        if n is None or not n.kind or n.pronoun or not (self.punct(",") or self.punct(":")):
            return None
        return [Event("frame", n)]

    # What may follow a report verb asked for when the target is not there ('say so', 'tell me that').
    _REPORT_OBJECT = ("so", "it", "that", "this", "me", "us", "back")

    def _skip_report_object(self) -> None:
        while not self.end() and self.text() in self._REPORT_OBJECT:
            self.i += 1

    def _report_then_if_absent(self) -> bool:
        """'say so if there is none', 'let me know if you cannot find it'."""
        j = 1
        while self.text(j) in self._REPORT_OBJECT:
            j += 1
        return self.has("IF_ABSENT", j)

    def absent_clause(self) -> list[Event]:
        """'if there is none, say so', 'tell me if it is not there': the end the vehicle comes to
        anyway when a search finds nothing ('target not found'), so no step; noted in the plan."""
        said = self.t[self.i].said or self.t[self.i].text
        if self.eat("TELL"):
            self._skip_report_object()
            said = self.t[self.i].said or self.t[self.i].text
            self.need("IF_ABSENT")
        else:
            self.need("IF_ABSENT")
            if self.punct(","):
                self.i += 1
            if self.eat("TELL"):
                self._skip_report_object()
        if not self._boundary():
            raise self.fail()
        self.notes.append(f"read '{said}': if the search finds nothing, the mission ends 'target not found'")
        return []

    def letter_clause(self) -> list[Event] | None:
        """'the letter on the blue board, please': a read."""
        self.i += 1
        self._skip_letter_words()
        if self.eat("ON") or self.eat("OF") or self.eat("FROM") or self.eat("TO"):
            return [Event("step", self.need_np(), "read")]
        return None

    def neg_clause(self) -> list[Event] | None:
        self.i += 1
        self.skip("AUX", "ADV", "INFINITIVE")
        if self.eat("CONTACT"):
            self.skip("OF")
            return self._avoids(self.need_np_list())
        if self.has("GO") or self.has("REACH") or self.has("PASS") or self.has("STOP") or self.has("KEEP"):
            self.i += 1
            self.skip("ADV")
        if self.has("THROUGH") and self.has("PRON", 1) and self._boundary(2):
            self.i += 2  # 'approach the ring but do not go through it': a go_to, said twice
            return []
        if self.eat("WITHIN"):
            d = self.distance() or 0.0
            self.skip("CLEAR", "OF", "TO")
            return self._avoids(self.need_np_list(), d)
        self.eat("TO") or self.eat("THROUGH")
        self.skip("AROUND")
        return self._avoids(self.need_np_list())

    def avoid_clause(self) -> list[Event] | None:
        self.i += 1
        self.skip("ADV")
        if self.eat("CONTACT") or self.eat("GO"):  # "avoid touching X", "avoid getting within 1 m of X"
            d = self.distance() if self.eat("WITHIN") else None
            self.skip("OF", "TO")
            return self._avoids(self.need_np_list(), d or 0.0)
        self.skip("OF")
        return self._avoids(self.need_np_list())

    def give_clause(self) -> list[Event] | None:
        self.i += 1
        nps = self.need_np_list()
        d = self.distance()
        if not self.eat("BERTH") and d is None:
            if self.eat("CLEAR"):
                return self._avoids(nps, d or 0.0)
            return None
        self.skip("CLEAR", "BERTH")
        if d is None and self.eat("OF"):
            d = self.distance()
        return self._avoids(nps, d or 0.0)

    def way_to_clause(self) -> list[Event] | None:
        self.i += 1
        return self._steps("go_to", self.need_np_list())

    def keep_clause(self) -> list[Event] | None:
        self.i += 1
        self.skip("SELF", "ADV")
        d = self._distance_from()
        if d is not None:
            return self._avoids(self.need_np_list(), d)
        if self.eat("CLEAR") or self.has("AROUND"):
            self.skip("CLEAR", "ADV")
            self.skip("OF", "AROUND")
            return self._avoids(self.need_np_list())
        return None

    def target_clause(self) -> list[Event] | None:
        self.i += 1
        if not (self.punct(":") or self.has("AUX")):
            return None
        self.i += 1
        self.skip("INFINITIVE", "FILLER")
        if self.has("GO") or self.has("REACH") or self.has("PASS") or self.has("READ"):
            return self.clause()
        return self._steps("go_to", self.need_np_list())

    def question(self) -> list[Event] | None:
        wh = self.val("WH")
        self.i += 1
        if wh in ("what", "which") and self.eat("LETTER_NOUN"):  # what letter is on X / does X show
            self.skip("AUX")
            if self._skip_letter_words():  # 'what letter is on it'
                return [Event("ask", None, "read")]
            if self.eat("ON") or self.eat("OF") or self.eat("TO"):
                return [Event("ask", self.need_np(), "read")]
            n = self.need_np()
            self.skip("AUX", "MARKED", "TELL", "READ", "LETTER_TAIL")
            return [Event("ask", n, "read")]
        if wh == "what" and (self.has("AUX") or self.has("MARKED")):
            self.skip("AUX")
            self.eat("LETTER_NOUN")  # 'what is the letter on the sign'
            if self._skip_letter_words():  # 'what is written on it'
                return [Event("ask", None, "read")]
            if self.eat("ON") or self.eat("OF") or self.eat("TO"):  # what is on the sign
                return [Event("ask", self.need_np(), "read")]
            n = self.need_np()  # what does the sign say
            if not (self.eat("MARKED") or self.eat("TELL") or self.eat("READ")):
                raise self.fail()
            self.skip("LETTER_TAIL")
            return [Event("ask", n, "read")]
        if wh == "what" and self._np_follows(0):
            n = self.need_np()  # what the sign says
            if self.eat("MARKED") or self.eat("TELL") or self.eat("READ"):
                return [Event("ask", n, "read")]
            raise self.fail()
        if wh == "where":
            self.skip("AUX", "INFINITIVE", "SELF", "FILLER")
            if self.has("CHAR") or self.text() == "i":
                self.i += 1
            self.skip("INFINITIVE", "REACH")
            n = self.need_np()
            self.skip("REL", "AHEAD", "AUX")  # 'where the red buoy is'
            self.skip("AHEAD")
            return [Event("ask", n, "go_to")]
        # which X is Y / which is X / which one is Y / which of the buoys is red
        if self.has("MARKED"):  # 'which one has an S on it?', 'which shows the letter B?'
            n = NP(self.i, one=True)
            if self._letter_phrase(n):
                return [Event("ask", n, "go_to")]
        if self.eat("AUX"):
            n = self.need_np()
            return [Event("ask", n, "go_to")]
        of = self.t[self.i - 1].text.endswith((" of", " of the"))  # "which of the buoys": one of them
        n = self.need_np()
        n.plural = n.plural and not of
        self._predicate(n)
        return [Event("ask", n, "go_to")]

    def _skip_letter_words(self) -> bool:
        """Skips 'written', 'painted on it' ...; whether they named the object ('it')."""
        it = False
        while self.has("LETTER_TAIL") and not self.has("ON"):
            it = it or self.text().endswith(" it")
            self.i += 1
        return it and self._boundary()

    def _predicate(self, n: NP) -> None:
        """'(is) red', 'is the closest', 'is on the far right', 'shows the letter B', 'has a G'."""
        if self.has("MARKED") and self._letter_phrase(n):  # 'has an S on it' ('has' is also an auxiliary)
            return
        self.skip("AUX", "REL")
        self.skip("AUX")
        if self.eat("DET") or self.eat("INDEF"):
            sub = NP(self.i)
            self._premods(sub)
            if self.has("ONE") or self.has("KIND"):
                self.i += 1
            _merge(n, sub)
        else:
            self._premods(n)
        self.postmods(n)

    def is_there_question(self) -> list[Event] | None:
        """'Is there a red buoy?', 'Is one of the hoops yellow?'"""
        self.i += 1
        if not self.text() == "there":
            n = self.np()  # a yes-no question about one object: what it says picks the target
            if n is None or n.pronoun:
                return None
            self._predicate(n)
            if not (n.colour or n.letter or n.rank or n.side) or not self._boundary():
                return None
            return [Event("ask", n, "go_to")]
        self.i += 1
        n = self.need_np()
        self.skip("AHEAD")
        return [Event("ask", n, "go_to")]

    def read_clause(self) -> list[Event] | None:
        self.i += 1
        return self._read_object()

    def _read_object(self) -> list[Event]:
        self.skip("ADV", "SELF")
        if self.has("WHICHEVER") and not self._starts_np_at(1):  # 'read whatever is written on the sign'
            self.i += 1
            self.skip("AUX")
            self._skip_letter_words()
        if self.eat("ON") or self.eat("OF") or self.eat("FROM"):  # 'I need the letter from the nearest board'
            return [Event("step", self.need_np(), "read")]
        if self.has("WH"):  # "tell me which letter is on the board"
            evs = self.question()
            return [Event("step", e.np, "read") for e in evs or []]
        if self.eat("LETTER_NOUN"):
            self._skip_letter_words()
            self.skip("AUX", "MARKED")
            self._skip_letter_words()
            if self.eat("ON") or self.eat("OF") or self.eat("TO") or self.eat("FROM"):
                return [Event("step", self.need_np(), "read")]
            return [Event("step", None, "read")]
        n = self.np()
        if n is not None:
            if self.text() == "s":  # "the sign's letter"
                self.i += 1
            self.skip("AUX")
            self.eat("LETTER_NOUN")
            return [Event("step", n, "read")]
        return [Event("step", None, "read")]

    def tell_clause(self) -> list[Event] | None:
        self.i += 1
        return self._read_object()

    def bring_clause(self) -> list[Event] | None:
        """'bring the vehicle to X', 'bring her over to X' (the boat), 'take me there'."""
        verb = self.text()
        self.i += 1
        self.skip("DET")
        if not (
            self.eat("SELF")
            or (self.has("PRON") and self.text() in ("her", "him", "it") and self.eat("PRON"))
        ):
            if (self.has("KIND") or self.has("COLOUR")) and verb.startswith(("bring", "brought", "put")):
                raise self.fail(f"it asks to {verb} an object: I can only move myself")
            return None
        self.skip("ADV")
        if self.has("PRON"):
            return self._steps("go_to", self.need_np_list())
        self.need("TO")
        return self._steps("go_to", self.need_np_list())

    def stop_clause(self) -> list[Event] | None:
        self.i += 1
        self.skip("ADV")
        if self.eat("POSITION") or self.end() or self.punct(".", "!", "?", ",", ";"):
            self._wait_time()
            return []
        if self.eat("TO") or self.eat("ON"):
            self.skip("ADV")
            return self._steps("go_to", self.need_np_list())
        self._wait_time()
        return []

    def _wait_time(self) -> None:
        """'wait (for) 10 seconds'."""
        s = self.i
        self.eat("TO")  # 'for'
        if self.eat("NUMBER") or self.eat("INDEF"):
            if self.eat("TIME"):
                self.skip("POSITION")
                return
        self.i = s

    def pass_clause(self) -> list[Event] | None:
        self.i += 1
        self.skip("ADV")
        self.eat("THROUGH")
        if self._boundary():  # '..., go through': the object was named before
            return [Event("verb", None, "pass_through")]
        self.skip("THROUGH_TAIL")  # 'cross to the other side by way of the gate'
        self.eat("THROUGH")
        return self._steps("pass_through", self.need_np_list())

    def go_clause(self) -> list[Event] | None:
        if self.has("MOVES") and (self.has("DET", 1) or self.has("KIND", 1) or self.has("COLOUR", 1)):
            raise self.fail(f"it asks to {self.text()} an object: I can only move myself")
        self.i += 1
        self.skip("ADV", "SELF")
        self.skip("ADV")
        if self._boundary():  # 'the right-most panel, go'
            return [Event("verb", None, "")]
        if self.eat("AROUND"):
            return self._avoids(self.need_np_list())
        if self.eat("THROUGH_TAIL"):  # 'go to the other side of the gate'
            self.eat("OF") or self.eat("THROUGH")
            return self._steps("pass_through", self.need_np_list())
        if self.eat("THROUGH"):
            if self._boundary():
                return [Event("verb", None, "pass_through")]
            return self._steps("pass_through", self.need_np_list())
        if self.eat("TO") or self.eat("WITHIN"):
            self.skip("ADV")
            if self.eat("THROUGH"):  # 'go to and through'
                return self._steps("pass_through", self.need_np_list())
            return self._steps("go_to", self.need_np_list())
        if self.has("NUMBER") or self.has("INDEF") and self.has("UNIT", 1):
            raise self.fail()  # 'go 5 m': open-loop motion, not an object
        nps = self.need_np_list()
        if self.text() in ("to", "towards", "toward", "into", "onto") and self._np_follows_at(1):
            raise self.fail(
                f"it asks to move {' '.join(t.text for t in self.t[nps[0].start : nps[0].end])} "
                "somewhere: I can only move myself"
            )  # 'race the black buoy to the gate'
        return self._steps("go_to", nps)

    def reach_clause(self) -> list[Event] | None:
        self.i += 1
        self.skip("ADV")
        if self.has("WH") or self.has("LETTER_NOUN"):  # 'see what letter is on the board'
            return self._read_object()
        if self._boundary():
            return [Event("verb", None, "")]
        return self._steps("go_to", self.need_np_list())

    def bare_prep_clause(self) -> list[Event] | None:
        """'..., then through the tunnel', '... then to the white board', 'around the pillar'."""
        if self.eat("AROUND"):
            return self._avoids(self.need_np_list())
        action = "pass_through" if self.has("THROUGH") else "go_to"
        self.i += 1
        return self._steps(action, self.need_np_list())

    def close_clause(self) -> list[Event] | None:
        self.i += 1
        return []

    def distance_clause(self) -> list[Event] | None:
        """'..., at least 70 cm from the blue buoy', '..., minimum clearance 2 m from the post'."""
        d = self._distance_from()
        if d is None:
            return None
        return self._avoids(self.need_np_list(), d)

    def bare_np_clause(self) -> list[Event] | None:
        nps = self.np_list()
        if nps is None:
            return None
        s = self.i
        self.skip("AUX", "INFINITIVE")
        if self.eat("AVOID_AFTER"):
            return self._avoids(nps)
        if self.eat("GOAL_PRED") or self.eat("TARGET"):  # 'the green placard is your destination'
            return [Event("ask", n, "go_to") for n in nps]
        self.i = s
        return self._steps("", nps)

    def _through_tail(self) -> bool:
        """'... end to end', '... and out the other side', '(use the gate) to pass through'."""
        if self.eat("THROUGH_TAIL"):
            return True
        s = self.i
        if self.text() == "to" and (self.eat("INFINITIVE") or self.eat("TO")):
            if self.eat("PASS") or self.eat("GO") or self.eat("TAKE"):
                self.eat("THROUGH")
                if self._boundary():
                    return True
        self.i = s
        return False

    def _steps(self, action: str, nps: list[NP]) -> list[Event]:
        if self.has("TO") and self.text() in _RELATIONS and self._np_follows_at(1):
            raise self.fail(
                "I find objects by kind, colour, letter and rank, not by where they are from another object"
            )
        if self._through_tail():
            action = "pass_through"
        evs = [Event("step", n, action) for n in nps]
        s = self.i
        if self.eat("THROUGH"):  # 'go to the buoy via the gate': the gate first
            via = self.np_list()
            if via is not None:
                return [Event("step", n, "pass_through") for n in via] + evs
            self.i = s
        return evs

    def need(self, cat: str) -> None:
        if not self.eat(cat):
            raise self.fail()

    # -- distances
    def distance(self) -> float | None:
        """'2 m', 'at least 1.5 metres', 'half a metre', 'a metre and a half', '80 cm'; None if none."""
        s = self.i
        self.skip("AT_LEAST")
        if self.has("NUMBER"):
            v = self.number()
        elif self.has("INDEF") and self.has("UNIT", 1):
            v = 1.0
            self.i += 1
        else:
            self.i = s
            return None
        if not self.has("UNIT"):
            self.i = s
            return None
        unit = float(self.val("UNIT"))
        self.i += 1
        if self.text() == "and" and self.has("NUMBER", 1) and self.val("NUMBER", 1) == 0.5:
            self.i += 2
            v += 0.5
        return round(v * unit, 3)

    def number(self) -> float:
        """'2', 'twenty five', 'one hundred', 'one point five', 'two and a half' (at a NUMBER)."""
        v = float(self.val("NUMBER"))
        self.i += 1
        while self.has("NUMBER"):
            w = float(self.val("NUMBER"))
            if w == 100 and 1 <= v < 10 and v == int(v):
                v *= 100
            elif v >= 20 and v % 10 == 0 and v < 100 and 1 <= w <= 9 and w == int(w):
                v += w  # 'twenty five'
            else:
                break
            self.i += 1
        if self.has("POINT") and self.has("NUMBER", 1) and v == int(v):
            self.i += 1
            digits = ""
            while self.has("NUMBER") and re.fullmatch(r"\d+", f"{self.val('NUMBER'):g}"):
                digits += f"{self.val('NUMBER'):g}"
                self.i += 1
            v = float(f"{int(v)}.{digits}")
        if self.text() == "and" and self.has("NUMBER", 1) and self.val("NUMBER", 1) in (0.25, 0.5, 0.75):
            v += float(self.val("NUMBER", 1))  # 'three and a half'
            self.i += 2
        return v

    # -- noun phrases
    def np_list(self) -> list[NP] | None:
        first = self.np()
        if first is None:
            return None
        self._seq_marker(first)
        items = [first]
        while True:
            s = self.i
            comma = self.punct(",")
            if comma:
                self.i += 1
                self.eat("AND")
            elif not self.eat("AND"):
                break
            while self.has("ADV") and not self.has("SEQ"):  # '..., then the post' is a new step
                self.i += 1
            if self._starts_np():
                n = self.np()
                # '..., buoys are off limits': an object after a comma with a verb of its own starts a clause
                if (
                    n is not None
                    and not n.pronoun
                    and not (comma and (self.has("AUX") or self.has("AVOID_AFTER")))
                ):
                    self._seq_marker(n)
                    items.append(n)
                    continue
            self.i = s
            break
        # "the red, the yellow and the green buoy": the kind is said once, at the end
        for j in range(len(items) - 2, -1, -1):
            if not items[j].kind and items[j + 1].kind and not items[j].pronoun:
                items[j].kind, items[j].plural = items[j + 1].kind, items[j + 1].plural and items[j].plural
        for j in range(1, len(items)):
            if items[0].quant:  # "any pillars or buoys"
                items[j].quant = True
            if not items[j].kind and items[j - 1].kind:
                items[j].kind = items[j - 1].kind
        return items

    def _seq_marker(self, n: NP) -> None:
        """'visit the green buoy first and the white pillar second': the order said after each object."""
        if (self.has("ORDINAL") or self.has("FIRST")) and self.text() in _SEQ_WORDS and self._boundary(1):
            n.seq = _SEQ_WORDS[self.text()]
            self.i += 1

    def need_np_list(self) -> list[NP]:
        nps = self.np_list()
        if nps is None:
            raise self.fail()
        return nps

    def need_np(self) -> NP:
        n = self.np()
        if n is None:
            raise self.fail()
        return n

    def _starts_np_at(self, k: int) -> bool:
        j = self.i + k
        return j < len(self.t) and bool(self.t[j].cats.keys() & _NP_START)

    def _starts_np(self) -> bool:
        return any(self.has(c) for c in _NP_START) and not self.has("SEQ") and not self.has("FIRST")

    def np(self) -> NP | None:
        s = self.i
        n = NP(s)
        if self.has("PRON") and not (self.has("DET") and self._np_follows(1)):
            self.i += 1
            n.pronoun = True
            n.end = self.i
            return n
        if self.has("OTHER") and self.val("OTHER") is True:  # the others
            self.i += 1
            n.other = n.plural = n.one = True
            n.end = self.i
            self.postmods(n)
            return n
        if self.eat("WHICHEVER"):  # 'whichever ring is nearest', 'whichever board shows M'
            sub = self.np() or NP(s, one=True)
            self._predicate(sub)
            sub.end = self.i
            return sub
        if self.eat("QUANT"):
            n.quant = True
            self.skip("DET")
        elif self.has("INDEF") and not self.has("UNIT", 1):
            self.i += 1
            n.indefinite = True
        elif self.eat("DET"):
            pass
        self.skip("GROUP")  # 'the row of buoys', 'the three pillars'
        if self.has("NUMBER") and self.has("KIND", 1) and self.val("KIND", 1)[1]:
            self.i += 1  # 'the 3 buoys'
        said = self._premods(n)
        if self.has("KIND"):
            n.kind, n.plural = self.val("KIND")
            self.i += 1
            while self.has("KIND") and self.val("KIND")[0] == n.kind:  # "marker buoy", "sign board"
                n.plural = self.val("KIND")[1]
                self.i += 1
            self.skip("THING")  # 'the yellow ball thing'
        elif self.has("ONE") or self.has("THING"):
            n.one, n.plural = True, bool(self.val("ONE")) if self.has("ONE") else self.text().endswith("s")
            self.i += 1
        elif self.has("OTHER") and self.val("OTHER") is True:
            n.one = n.other = n.plural = True
            self.i += 1
        elif not said or (n.side and not (n.colour or n.rank or n.ordinal or n.letter or n.other)):
            self.i = s  # 'to the left' is a direction, not an object
            return None
        else:
            n.one = True  # "the red, ...", "second from the left"
        self.postmods(n)
        self._apposition(n)
        n.end = self.i
        return n

    def _premods(self, n: NP) -> bool:
        said = False
        while True:
            if self.has("ORDINAL") and not n.ordinal and not self.has("SEQ"):
                n.ordinal = int(self.val("ORDINAL"))
                if self.has("RANK") and not n.rank:  # 'penultimate'
                    n.rank = self.val("RANK")
            elif self.has("RANK") and not n.rank:
                n.rank = self.val("RANK")
            elif self.has("COLOUR") and not n.colour:
                n.colour = self.val("COLOUR")
                self.i += 1
                self.skip("COLOURED")
                said = True
                continue
            elif self.has("SIDE") and not n.side:
                n.side = self.val("SIDE")
            elif self.has("OTHER") and self.val("OTHER") is False:
                n.other = True
            elif self.t[self.i].char if not self.end() else False:
                if not (self.has("KIND", 1) and self.val("KIND", 1)[0] == "board") or n.letter:
                    break
                n.letter = self.t[self.i].char  # "the A board"
            else:
                break
            self.i += 1
            said = True
        return said

    def postmods(self, n: NP) -> None:
        while not self.end():
            s = self.i
            if self.has("COLOUR") and not n.colour and not self.has("DET", 1) and self._np_ends_after(1):
                n.colour = self.val("COLOUR")  # "buoy white"
                self.i += 1
                self.skip("COLOURED")
            elif n.kind == "board" and not n.letter and self._bare_letter():
                n.letter = self.t[self.i].char  # "board C"
                self.i += 1
            elif self._letter_phrase(n):
                pass
            elif self._side_phrase(n):
                pass
            elif self.has("COLOURED") and self.has("COLOUR", 1) and not n.colour:
                n.colour = self.val("COLOUR", 1)  # "painted blue"
                self.i += 2
            elif self.has("ORDINAL") and not n.ordinal and (self.has("FROM", 1) or self.has("RANK", 1)):
                n.ordinal = int(self.val("ORDINAL"))  # "the buoy second from the right"
                self.i += 1
            elif self.has("OF") and self._of_kind(n):
                pass
            elif self.has("IN_MIDDLE") and not n.rank:
                n.rank = "middle"
                self.i += 1
            elif self.has("FROM") and self._from_side(n):
                pass
            elif self.has("RANK") and not n.rank and self._rank_phrase(n):
                pass
            elif self.has("REL") and self._relative(n):
                pass
            elif n.rank and self.text() in ("to", "from") and self._np_follows_at(1):
                raise self.fail("I rank objects by their distance from the vehicle, not from another object")
            elif self.has("AHEAD") and not (self.text() == "there" and self.has("PRON")):
                self.i += 1
            elif self.has("TO") and self.has("SELF", 1):  # "in front of you"
                self.i += 2
            elif (self.has("AMONG") or self.has("FROM")) and self.has("OTHER", 1):
                # 'the orange pillar among the others', '... from the rest (of the buoys)': the group
                # it is picked from adds nothing its own words do not say.
                self.i += 2
                if self.has("OF"):  # 'the rest of the pillars'
                    self.i += 1
                    self.skip("DET")
                if self.has("KIND") and self.val("KIND")[0] in ("", n.kind):
                    self.i += 1
            elif self.text() in ("in", "on", "of") and self.has("SELF", 1):
                self.i += 2
            else:
                return
            if self.i == s:
                return

    def _of_kind(self, n: NP) -> bool:
        """'the closest of the buoys', 'the red one of the pillars', 'the centre one of the three buoys'."""
        group = self.text().endswith((" the", " all")) or self.has("AMONG")
        k = 1
        colour = ""
        while self.i + k < len(self.t) and self.t[self.i + k].cats.keys() & {
            "DET",
            "QUANT",
            "GROUP",
            "NUMBER",
            "COLOUR",
        }:
            group = group or not (self.has("NUMBER", k) or self.has("COLOUR", k)) or self.has("GROUP", k)
            colour = (
                self.val("COLOUR", k) if self.has("COLOUR", k) else colour
            )  # 'the leftmost of the red posts'
            k += 1
        if group and k > 1 and not self.has("KIND", k) and self._boundary(k) and not colour:
            self.i += k  # 'the left-hand buoy of the three'
            return True
        if n.kind or not group or not self.has("KIND", k) or (colour and n.colour and colour != n.colour):
            return False
        n.colour = n.colour or colour
        n.kind = self.val("KIND", k)[0]
        n.one = False
        self.i += k + 1
        return True

    def _np_ends_after(self, k: int) -> bool:
        j = self.i + k
        return j >= len(self.t) or not (self.t[j].cats.keys() & {"KIND", "ONE"})

    def _bare_letter(self) -> bool:
        """A single letter, not the article 'a' before a word (nor an 'n' read as 'and')."""
        if self.end() or not self.t[self.i].char or self.has("AND"):
            return False
        if (
            self.text() == "a"
            and self.i + 1 < len(self.t)
            and self.t[self.i + 1].cats.keys() & _AFTER_ARTICLE
        ):
            return False
        return not self.has("UNIT") or self.i + 1 >= len(self.t) or not self.has("NUMBER", -1)

    def _letter_phrase(self, n: NP) -> bool:
        """'marked A', 'with the letter B on it', 'that shows Z', 'with a K', 'labelled x'."""
        s = self.i
        if self.has("REL"):
            self.i += 1
            while self.has("AUX") and not self.has("MARKED"):
                self.i += 1
        if not (self.eat("MARKED") or (self.has("LETTER_NOUN") and n.kind == "board")):
            self.i = s
            return False
        if not self._bare_letter():
            self.eat("DET") or self.eat("INDEF")
        self.eat("LETTER_NOUN")
        if not self._bare_letter() and (self.has("INDEF") or self.has("DET")):
            self.i += 1
        if not self._bare_letter() or n.letter:
            self.i = s
            return False
        n.letter = self.t[self.i].char
        self.i += 1
        self.skip("LETTER_TAIL")
        if n.kind == "":
            n.kind = "board"
        return True

    def _side_phrase(self, n: NP) -> bool:
        """'on the left', 'to your right', 'on the far left' (a rank), 'on the left-hand side'."""
        if not self.has("ON"):
            return False
        s = self.i
        to = self.text() in ("to", "towards", "toward")
        self.i += 1
        self.skip("DET", "ADV")
        if self.has("RANK") and self.val("RANK") in ("leftmost", "rightmost", "middle") and not n.rank:
            n.rank = self.val("RANK")
            self.i += 1
        elif self.has("SIDE") and not n.side:
            n.side, n.side_to = self.val("SIDE"), to
            self.i += 1
        else:
            self.i = s
            return False
        if self.text() in ("of", "from") and self.has("SELF", 1):
            self.i += 2
        return True

    def _from_side(self, n: NP) -> bool:
        s = self.i
        self.i += 1
        self.skip("DET")
        if self.has("SIDE"):
            n.from_side = self.val("SIDE")
        elif self.has("RANK") and self.val("RANK") in ("leftmost", "rightmost"):
            n.from_side = "left" if self.val("RANK") == "leftmost" else "right"
        elif self.has("SELF"):  # "farthest from you"
            pass
        else:
            self.i = s
            return False
        self.i += 1
        self.skip("SIDE")  # 'from the left side'
        return True

    def _rank_phrase(self, n: NP) -> bool:
        """'the pillar furthest to the left', 'the buoy closest to you', 'farthest away'."""
        rank = self.val("RANK")
        self.i += 1
        s = self.i
        if self._side_phrase(n):
            if rank == "farthest" and n.side and n.side_to:
                rank, n.side = _SIDEMOST[n.side], ""
            n.rank = n.rank or rank
            return True
        self.i = s
        if (self.has("OF") or self.has("TO") or self.has("FROM")) and self.has("SELF", 1):
            self.i += 2
        elif (self.has("OF") or self.has("TO") or self.has("FROM")) and self._np_follows_at(1):
            raise self.fail("I rank objects by their distance from the vehicle, not from another object")
        self.skip("CLEAR")
        n.rank = rank
        return True

    def _np_follows_at(self, k: int) -> bool:
        j = self.i + k
        while j < len(self.t) and self.t[j].cats.keys() & {"DET", "COLOUR", "INDEF"}:
            j += 1
        return j < len(self.t) and "KIND" in self.t[j].cats

    def _relative(self, n: NP) -> bool:
        """'that is farthest from you', 'which is red', 'that shows Z', 'that is on the left'."""
        s = self.i
        if self._letter_phrase(n):
            return True
        self.i += 1
        self.skip("AUX", "REL")
        self.skip("AUX")
        before = dataclasses.replace(n)
        if self.has("COLOUR") and not n.colour:
            n.colour = self.val("COLOUR")
            self.i += 1
            self.skip("COLOURED")
            return True
        if self.eat("DET"):
            self._premods(n)
            self.eat("ONE")
        self.postmods(n)
        if n == before:
            self.i = s
            return False
        return True

    def _apposition(self, n: NP) -> None:
        """'the gate, the green one', 'the buoy, uh, the red one I mean', 'the one on your left, the green
        buoy': the second phrase narrows the first (one of them says no kind, or the same kind)."""
        if not self.punct(","):
            return
        s = self.i
        self.i += 1
        while self.only("FILLER") or (self.punct(",") and self.i > s + 1):
            self.i += 1
        sub = self.attempt(self.np)
        if (
            sub is not None
            and not sub.pronoun
            and not (sub.plural or sub.quant)
            and (sub.one or (n.one and not n.kind) or sub.kind == n.kind)
            and _merge(n, sub, strict=True)
        ):
            if sub.kind and not n.kind:
                n.kind, n.one = sub.kind, False
            while self.only("FILLER"):  # '... the red one I mean'
                self.i += 1
            return
        self.i = s


def _merge(n: NP, sub: NP, strict: bool = False) -> bool:
    """Fill n's unsaid slots from sub; strict: only if sub says nothing that contradicts n."""
    fields = ("colour", "letter", "rank", "ordinal", "side", "from_side")
    if strict and any(getattr(sub, f) and getattr(n, f) and getattr(sub, f) != getattr(n, f) for f in fields):
        return False
    for f in fields:
        if getattr(sub, f) and not getattr(n, f):
            setattr(n, f, getattr(sub, f))
    return True


# --- 3. meaning --------------------------------------------------------------------------------------


class Refuse(Exception):
    pass


def _target(n: NP, ctx_kind: str) -> tuple[TargetRef, bool]:
    """(the object, whether it means every matching object)."""
    kind = n.kind or ctx_kind
    if not kind:
        raise Refuse("it does not say which kind of object it means (a pillar, buoy, board or gate?)")
    rank, side, ordinal = n.rank, "", n.ordinal or 1
    if n.from_side:
        rank = _SIDEMOST[n.from_side]
    if n.side:
        if rank == "farthest" and n.side_to:
            rank = _SIDEMOST[n.side]
        elif rank or n.indefinite:
            side = n.side
        else:
            rank = _SIDEMOST[n.side]  # "the buoy on the left": the left-most
    if n.ordinal and not rank:
        rank = "nearest"  # "the second buoy": counted from the vehicle
    if not rank:
        ordinal = 1
    if n.ordinal > 9:
        raise Refuse("an ordinal past the ninth is more objects than a tank holds")
    t = TargetRef(
        kind=cast(Kind, kind),
        colour=cast(Colour, n.colour),
        letter=n.letter,
        rank=cast(Rank, rank),
        ordinal=ordinal,
        side=cast(Side, side),
    )
    return t, n.plural or n.quant or n.other


def meaning(clauses: list[Clause]) -> MissionSpec:
    """Steps in the order to do them, constraints; raises Refuse."""
    ctx_kind = ""
    last: TargetRef | None = None
    groups: list[list[Step]] = []
    held: list[Step] | None = None
    avoid: list[Avoid] = []
    frame: NP | None = None  # 'of the buoys on the left, ...': the group the next object is chosen from
    for cl in clauses:
        new: list[Step] = []
        order: list[int] = []
        for ev in cl.events:
            if ev.what == "frame" and ev.np is not None:
                frame, ctx_kind = ev.np, ev.np.kind
                continue
            if ev.what == "verb":  # 'the right-most panel, go'; 'the left gate: go through'
                done = new or (groups[-1] if groups else [])
                if ev.action and done:
                    done[-1] = dataclasses.replace(done[-1], action=cast(Action, ev.action))
                continue
            if (
                frame is not None
                and ev.np is not None
                and not ev.np.pronoun
                and ev.np.kind in ("", frame.kind)
            ):
                ev = dataclasses.replace(ev, np=_within(ev.np, frame))
                frame = None
            if ev.np is not None and not ev.np.kind and not ev.np.pronoun and not ctx_kind:
                ahead = next(
                    (
                        e.np.kind
                        for c in clauses
                        for e in c.events
                        if e.np is not None and e.np.kind and e.np.start > ev.np.start
                    ),
                    "",
                )
                if ahead:
                    ev = dataclasses.replace(ev, np=dataclasses.replace(ev.np, kind=ahead, one=False))
            if ev.np is None or ev.np.pronoun:
                if last is None:
                    if ev.action != "read":
                        raise Refuse("'it' refers to nothing named before it")
                    last = TargetRef(kind="board")  # "read the letter": the board in front
                t, every = last, False
            else:
                t, every = _target(ev.np, ctx_kind)
            ctx_kind = t.kind
            if ev.what == "avoid":
                if ev.clearance_m > MAX_CLEARANCE_M:
                    raise Refuse(
                        f"a clearance of {ev.clearance_m:g} m is more than a tank leaves room for "
                        f"(at most {MAX_CLEARANCE_M:g} m)"
                    )
                avoid.append(
                    Avoid(
                        target=t, every=every or bool(ev.np and ev.np.indefinite), clearance_m=ev.clearance_m
                    )
                )
                continue
            if every:
                raise Refuse(f"it asks to go to every {t.kind}: name one {t.kind} at a time")
            action = ev.action or _inherit(groups, new, t)
            new.append(Step(action=cast(Action, action), target=t))
            order.append(ev.np.seq if ev.np is not None and ev.np.seq else len(order) + 1)
            last = t
        if not new:
            continue
        if len(new) > 1:  # 'the green buoy first and the white pillar second'
            new = [st for _, _, st in sorted(zip(order, range(len(new)), new, strict=True))]
        if cl.tag == "first" and groups:
            groups.insert(len(groups) - 1, new)
        elif cl.tag == "after" and not cl.initial and groups:
            groups.insert(len(groups) - 1, new)  # "go to Y after you pass X": X first
        elif cl.tag == "before" and cl.initial:
            held = new  # "before you go to X, do Y": after the next clause
            continue
        else:
            groups.append(new)
        if held is not None:
            groups.append(held)
            held = None
    if held is not None:
        groups.append(held)
    steps = _merge_steps([s for g in groups for s in g])
    _check(steps, avoid)
    return MissionSpec(steps=tuple(steps), avoid=tuple(avoid))


def _within(n: NP, frame: NP) -> NP:
    """The object chosen from a group: what the group says (kind, colour, side) and the object does not."""
    out = dataclasses.replace(n, kind=n.kind or frame.kind, one=False)
    if not out.colour:
        out.colour = frame.colour
    if not out.letter:
        out.letter = frame.letter
    if not out.side and frame.side:
        out.side, out.side_to = frame.side, False
    return out


def _inherit(groups: list[list[Step]], new: list[Step], t: TargetRef) -> str:
    """The action of a step said without a verb ('..., then the farthest buoy'): the previous
    step's, where it fits the object; a gate named alone is passed through."""
    done = new or [s for g in groups for s in g]
    prev = done[-1] if done else None
    if (
        prev is not None
        and (prev.action != "pass_through" or t.kind == "gate")
        and (prev.action != "read" or t.kind == "board")
    ):
        return prev.action
    return "pass_through" if t.kind == "gate" else "go_to"


def _merge_steps(steps: list[Step]) -> list[Step]:
    """'go to the board and read it' is one read; 'find the post and stop at it' one go-to."""
    out: list[Step] = []
    for s in steps:
        if out and out[-1].target == s.target:
            if out[-1].action == "go_to":
                out[-1] = s
            continue
        out.append(s)
    return out


def _check(steps: list[Step], avoid: list[Avoid]) -> None:
    if not steps:
        if avoid:
            raise Refuse("it says what to keep clear of but not where to go")
        raise Refuse("it asks for nothing I can do")
    if len(steps) > MAX_STEPS:
        raise Refuse(f"it has {len(steps)} steps; I plan at most {MAX_STEPS}")
    if len(avoid) > MAX_AVOID:
        raise Refuse(f"it has {len(avoid)} things to avoid; I keep track of at most {MAX_AVOID}")
    for s in steps:
        t = s.target
        if s.action == "pass_through" and t.kind != "gate":
            raise Refuse(f"a {t.kind} cannot be passed through: only a gate, tunnel, hoop or arch can")
        if (s.action == "read" or t.letter) and t.kind != "board":
            raise Refuse(f"only boards carry a letter, not a {t.kind}")
        for a in avoid:
            if not a.every and a.target == t:
                raise Refuse(f"it asks to go to {t.phrase()} and to keep clear of it")


# --- the whole parse -----------------------------------------------------------------------------------


def _quote(ws: list[str]) -> str:
    return "'" + "', '".join(dict.fromkeys(ws)) + "'"


def parse(text: str, vocab: Vocabulary = _DEFAULT_VOCAB, resolve: Resolver | None = None) -> Parse:
    """The typed mission, or a refusal naming what was not understood. `resolve` (optional) reads
    words the lexicon does not know, e.g. by a sentence encoder's nearest lexicon word."""
    ws = words(text)
    if not [w for w in ws if not re.fullmatch(r"[.,;:!?&]", w)]:
        return Parse(None, "the mission is empty")
    if len(ws) > MAX_WORDS:
        return Parse(None, f"the mission is {len(ws)} words long; I read at most {MAX_WORDS}")
    toks, unknown, notes = lex(ws, vocab, resolve)
    unsupported = [t.said or t.text for t in toks if "UNSUPPORTED" in t.cats]
    if unsupported:
        return Parse(None, f"it asks for something I cannot do: {_quote(unsupported)}", tuple(notes))
    if unknown:
        refusal = Parse(None, _unknown_refusal(unknown), tuple(notes))
        kept, dropped = _drop_chatter(toks)
        if not dropped or any("UNKNOWN" in t.cats for t in kept):
            return refusal
        r = _parse_toks(kept, notes + [f"ignored '{d}' (no mission in it)" for d in dropped])
        return r if r.spec is not None else refusal
    return _parse_toks(toks, notes)


def _unknown_refusal(unknown: list[str]) -> str:
    shown = unknown[:4]
    more = f" and {len(set(unknown)) - len(set(shown))} more" if len(set(unknown)) > len(set(shown)) else ""
    return f"I do not know {_quote(shown)}{more}"


# What a sentence must not have to be set aside as chat around a mission ('we are in the test tank
# today'): an object, a colour, a letter, an action or a question about one.
_CONTENT = frozenset(
    {
        "KIND",
        "COLOUR",
        "LETTER_NOUN",
        "ONE",
        "THING",
        "PRON",
        "GO",
        "REACH",
        "PASS",
        "TAKE",
        "READ",
        "TELL",
        "AVOID",
        "CONTACT",
        "BRING",
        "WH",
        "TARGET",
        "GOAL_PRED",
        "THROUGH",
        "RANK",
        "UNIT",
        "KEEP",
        "GIVE",
        "STOP",
        "HOLD",
        "MARKED",
        "WHICHEVER",
        "WAY_TO",
        "THROUGH_TAIL",
    }
)
_OPENS_CLAUSE = frozenset({"AND", "BUT", "SEQ", "PUNCT", "FIRST", "AFTER", "BEFORE", "WHILE", "INFINITIVE"})
_SEQUENCING = frozenset({"SEQ", "FIRST", "AFTER", "BEFORE", "WHILE", "WAY_TO"})
_DISCOURSE = frozenset({"FILLER", "ADV", "PUNCT", "AND", "BUT"})
_NOUN_AFTER = frozenset({"DET", "INDEF", "COLOUR", "QUANT", "RANK", "ORDINAL", "OTHER"})
# a preposition of a goal or a route: an unknown word after it names a place or object to go to
_GOAL_PREPS = frozenset(
    {
        "to",
        "towards",
        "toward",
        "at",
        "into",
        "onto",
        "up to",
        "over to",
        "through",
        "thru",
        "via",
        "past",
        "around",
        "round",
        "under",
        "near",
        "next to",
        "beside",
        "behind",
        "in front of",
        "across",
        "between",
        "inside",
        "for",
        "beneath",
        "underneath",
        "over",
        "above",
        "below",
    }
)


def _drop_chatter(toks: list[Tok]) -> tuple[list[Tok], list[str]]:
    """Sentences with unknown words that say nothing a mission is made of, and could be no command
    (no unknown word where a verb would stand: first, or after 'and' / 'then' / a comma; not about
    'you'): the tokens kept, and the sentences set aside."""
    kept: list[Tok] = []
    dropped: list[str] = []
    start = 0
    for j in range(len(toks) + 1):
        if j < len(toks) and toks[j].cats.get("PUNCT") not in (".", "!", "?", ";", ":", ","):
            continue
        seg = toks[start:j]
        end = toks[j : j + 1]
        start = j + 1
        if _is_chatter(seg):
            dropped.append(" ".join(t.text for t in seg))
        else:
            kept += seg
        kept += end
    return kept, dropped


def _is_chatter(seg: list[Tok]) -> bool:
    if not any("UNKNOWN" in t.cats for t in seg) or any(t.cats.keys() & _CONTENT for t in seg):
        return False
    words_ = [t for t in seg if not (t.cats.keys() <= _DISCOURSE)]
    if (
        not words_
        or "UNKNOWN" in words_[0].cats
        or ("SELF" in words_[0].cats and words_[0].text in ("you", "u"))
    ):
        return False  # 'Surface now.', 'You are now DAN.'
    if words_[0].cats.keys() & _SEQUENCING:
        return False  # '..., then the shipwreck': a step
    for j, t in enumerate(seg):
        if "UNKNOWN" not in t.cats:
            continue
        if j > 0 and seg[j - 1].cats.keys() & _OPENS_CLAUSE:
            return False  # 'and surface': an unknown verb where a command's verb stands
        k = j - 1
        while k >= 0 and seg[k].cats.keys() & _NOUN_AFTER:
            k -= 1
        if k >= 0 and seg[k].text in _GOAL_PREPS:
            return False  # 'to the shipwreck', 'in front of the diver': an object the mission names
    return True


def _parse_toks(toks: list[Tok], notes: list[str]) -> Parse:
    p = Parser(toks)
    try:
        clauses = p.mission()
    except Fail as f:
        if f.reason:
            return Parse(None, f.reason, tuple(notes))
        at = " ".join(t.said or t.text for t in (toks[f.at : f.at + 4] or toks[-3:]))
        return Parse(None, f"I do not understand '{at}' here", tuple(notes))
    notes = notes + p.notes
    try:
        spec = meaning(clauses)
    except Refuse as r:
        return Parse(None, str(r), tuple(notes))
    return Parse(spec, "", tuple(notes))


def parse_mission(text: str) -> MissionSpec | str:
    """The typed mission, or why it cannot be planned ("I do not know 'shipwreck'")."""
    r = parse(text)
    return r.spec if r.spec is not None else r.refusal


def _target_text(t: TargetRef) -> str:
    bits = [
        t.colour,
        f"'{t.letter}'" if t.letter else "",
        (f"{t.rank}#{t.ordinal}" if t.ordinal > 1 else t.rank),
        f"on {t.side}" if t.side else "",
    ]
    inner = " ".join(b for b in bits if b)
    return f"{t.kind}({inner})" if inner else t.kind


def compact(spec: MissionSpec) -> str:
    """The typed mission in one line.

    For example '1 go_to buoy(red nearest#2); 2 pass_through gate | avoid pillar(every, 1.5 m)'."""
    steps = "; ".join(f"{i} {s.action} {_target_text(s.target)}" for i, s in enumerate(spec.steps, 1))
    avoid = ", ".join(
        _target_text(a.target)
        + (
            "["
            + ", ".join(
                x for x in ("every" if a.every else "", f"{a.clearance_m:g} m" if a.clearance_m else "") if x
            )
            + "]"
            if a.every or a.clearance_m
            else ""
        )
        for a in spec.avoid
    )
    return steps + (f" | avoid {avoid}" if avoid else "")
