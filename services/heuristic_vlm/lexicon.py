"""The mission grammar's words: a synonym lexicon per slot of `shared.mission_spec`, and the
grammar words (verbs, prepositions, connectives) the parser builds a mission from.

Each entry is a category, a value and its phrases (one or more words). The parser
(`services.heuristic_vlm.grammar`) reads text as a sequence of these categories; a word found in
no entry is unknown, and a mission with an unknown word is refused, naming it. `LEXICON.md` beside
this file is generated from these tables (`python -m services.heuristic_vlm.lexicon`), and a test
checks that it has not drifted.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any


@dataclasses.dataclass(frozen=True)
class Entry:
    """One category of words: value -> the phrases that say it."""

    category: str
    doc: str
    words: Mapping[Any, tuple[str, ...]]
    slot: str = ""  # the MissionSpec slot it fills, if any


def _verb(*bases: str) -> tuple[str, ...]:
    """A verb's forms (go -> go goes going gone went): regular endings plus a few irregular ones."""
    irregular = {"go": ("went", "gone"), "get": ("got", "gotten", "getting"), "come": ("came",),
                 "swim": ("swam", "swum", "swimming"), "drive": ("drove", "driven"), "find": ("found",),
                 "take": ("took", "taken"), "stop": ("stopped", "stopping"), "keep": ("kept",),
                 "hold": ("held",), "read": (), "steer": (), "give": ("gave", "given"), "hit": ("hitting",),
                 "run": ("ran", "running"), "tell": ("told",), "say": ("said",), "make": ("made",),
                 "seek": ("sought",), "strike": ("struck",), "leave": ("left",), "ram": ("rammed", "ramming"),
                 "travel": ("travelled", "travelling"), "show": ("shown",)}  # fmt: skip
    out: list[str] = []
    for phrase in bases:
        head, _, rest = phrase.partition(" ")
        tail = f" {rest}" if rest else ""
        if head.endswith("e") and not head.endswith("ee"):
            forms = [head, head + "s", head[:-1] + "ing", head + "d"]
        elif head.endswith(("s", "sh", "ch", "x")):
            forms = [head, head + "es", head + "ing", head + "ed"]
        elif head.endswith("y") and head[-2] not in "aeiou":
            forms = [head, head[:-1] + "ies", head + "ing", head[:-1] + "ied"]
        else:
            forms = [head, head + "s", head + "ing", head + "ed"]
        if head in ("go", "do"):
            forms[1] = head + "es"
        if re.fullmatch(r"[^aeiou]*[aeiou][bdgmnprt]", head):  # one syllable, short vowel: clip -> clipping
            forms += [head + head[-1] + "ing", head + head[-1] + "ed"]
        forms.extend(irregular.get(head, ()))
        out.extend(f + tail for f in dict.fromkeys(forms) if f != "left")  # 'left' is a side, never 'leave'
    return tuple(dict.fromkeys(out))


# 'the penultimate pillar': an ordinal and a rank in one word (in both categories)
_PENULTIMATE = ("penultimate", "second to last", "second last", "last but one", "one before last")

# --- the slots of a target ----------------------------------------------------------------------

KIND = Entry("KIND", "the kind of object (TargetRef.kind); a plural says 'every' in an avoid", {
    ("pillar", False): ("pillar", "post", "column", "pole", "pile", "piling", "pylon", "stake", "piller", "pilar",
                        "poll"),
    ("pillar", True): ("pillars", "posts", "columns", "poles", "piles", "pilings", "pylons", "stakes", "pillers",
                       "polls"),
    ("buoy", False): ("buoy", "bouy", "bouey", "ball", "sphere", "float", "orb", "marker", "marker buoy",
                      "marker ball", "boy", "booey", "buoi"),
    ("buoy", True): ("buoys", "bouys", "balls", "spheres", "floats", "orbs", "markers", "marker buoys", "boys",
                     "booeys"),
    ("board", False): ("board", "sign", "signboard", "sign board", "panel", "placard", "plate", "plaque",
                       "letter board", "sign post", "signpost", "notice board", "noticeboard", "letterboard",
                       "letter sign", "letter panel", "display board", "target board"),
    ("board", True): ("boards", "signs", "signboards", "sign boards", "panels", "placards", "plates", "plaques",
                      "letter boards", "notice boards", "noticeboards", "letter signs", "letter panels"),
    ("gate", False): ("gate", "tunnel", "hoop", "ring", "arch", "archway", "portal", "gateway", "doorway",
                      "passage", "opening", "frame"),
    ("gate", True): ("gates", "tunnels", "hoops", "rings", "arches", "archways", "portals", "gateways",
                     "doorways", "passages", "openings", "frames"),
}, slot="kind")  # fmt: skip

COLOUR = Entry("COLOUR", "TargetRef.colour: the seven colours of the library, nothing in between", {
    "red": ("red",), "orange": ("orange",), "yellow": ("yellow",), "green": ("green",), "blue": ("blue",),
    "white": ("white",), "black": ("black",),
}, slot="colour")

RANK = Entry("RANK", "TargetRef.rank: a superlative; 'far left', 'furthest left' are left-most (a rank, not a side)", {
    "nearest": ("nearest", "closest", "near", "nearer", "closer", "most near", "closests", "nearset"),
    "farthest": ("farthest", "furthest", "far", "farther", "further", "most distant", "most remote", "remotest",
                 "far away", "farthest away", "furthest away", "last", "far off", "distant", "farthest out",
                 "furthest out", "outermost", "furthermost", "farthermost", "most far", "far most", "most faraway",
                 "farthest off", "furthest off", *_PENULTIMATE),
    "leftmost": ("leftmost", "left most", "far left", "extreme left", "furthest left", "farthest left",
                 "most left", "left hand most", "left end", "left hand end", "end on the left", "leftmost end",
                 "left most end", "very left", "utmost left", "outermost left"),
    "rightmost": ("rightmost", "right most", "far right", "extreme right", "furthest right", "farthest right",
                  "most right", "right hand most", "right end", "right hand end", "end on the right",
                  "rightmost end", "right most end", "very right", "utmost right", "outermost right"),
    "middle": ("middle", "centre", "center", "central", "centremost", "centermost", "midmost", "mid",
               "in between", "between", "middlemost", "center most", "centre most", "innermost", "centermost one",
               "mid most", "dead centre", "dead center"),
}, slot="rank")  # fmt: skip

SIDE = Entry("SIDE", "TargetRef.side (or, with no superlative, the left-most / right-most): as the vehicle sees it", {
    "left": ("left", "left hand", "lefthand", "port", "left side", "left hand side", "port side",
             "portside", "port hand", "larboard", "port hand side"),
    "right": ("right", "right hand", "righthand", "starboard", "right side", "right hand side",
              "starboard side", "starboard hand", "starboard hand side"),
}, slot="side")

_ORDINALS: dict[int, tuple[str, ...]] = {
    1: ("first", "1st"), 2: ("second", "2nd", "seccond", "secnd", *_PENULTIMATE), 3: ("third", "3rd", "thrid"),
    4: ("fourth", "4th"), 5: ("fifth", "5th"), 6: ("sixth", "6th"), 7: ("seventh", "7th"), 8: ("eighth", "8th"),
    9: ("ninth", "9th"),
}
ORDINAL = Entry("ORDINAL", "TargetRef.ordinal, with a rank: 'second from the left', 'second-closest', 'number two'", {
    k: (*v, f"number {w}", f"number {k}", f"no {k}")
    for (k, v), w in zip(_ORDINALS.items(), ("one", "two", "three", "four", "five", "six", "seven", "eight", "nine"),
                         strict=True)
}, slot="ordinal")

# 'the pillar number two from the left', 'buoy no 3'


LETTER = Entry("LETTER_NOUN", "the noun of a board's letter (TargetRef.letter is a single character A-Z)", {
    "letter": ("letter", "letters", "character", "characters", "symbol", "glyph", "the letter", "capital letter",
               "capital", "big letter", "large letter", "bold letter", "huge letter", "giant letter", "painted letter",
               "its letter", "its character", "the letter on it", "label", "marking", "markings", "inscription",
               "writing", "lettering", "initial", "the character", "its symbol", "its label"),
})

MARKED = Entry("MARKED", "introduces a board's letter: 'marked A', 'with a K on it', 'that shows Z'", {
    "marked": ("marked", "marked with", "labeled", "labelled", "labeled with", "labelled with", "tagged",
               "showing", "shows", "show", "displaying", "displays", "display", "bearing", "bears", "bear",
               "has", "have", "having", "carrying", "carries", "reads", "reading", "says", "saying",
               "printed with", "painted with", "lettered", "with", "carry", "carried", "stencilled", "stenciled",
               "stencilled with", "stenciled with", "inscribed", "inscribed with", "engraved", "engraved with",
               "etched", "etched with", "featuring", "features", "feature", "sporting", "whose letter is",
               "whose letter", "with letter", "with the letter", "whose character is", "whose symbol is",
               "printed", "painted", "written", "that says", "that reads", "which says", "which reads"),
})
LETTER_TAIL = Entry("LETTER_TAIL", "after a letter, adds nothing: 'with a Q painted on it'", {
    "": ("on it", "painted on it", "written on it", "printed on it", "on its face", "on the front", "on them",
         "painted", "written", "printed", "on", "shown", "displayed", "drawn", "drawn on it", "shown on it",
         "stencilled on it", "stenciled on it", "stencilled", "stenciled", "inscribed on it", "engraved on it",
         "etched on it", "appears", "appear", "appearing",
         "on its front", "on the face", "on the side", "in big letters"),
})

NUMBER = Entry("NUMBER", "a number of a distance (digits too: 1.5, 1,5)", {
    0.5: ("half", "half a", "a half", "half of a"), 1.0: ("one",), 1.5: ("one and a half", "1 and a half"),
    2.0: ("two", "a couple of", "couple of"), 2.5: ("two and a half", "2 and a half"), 3.0: ("three",),
    4.0: ("four",), 5.0: ("five",), 6.0: ("six",), 7.0: ("seven",), 8.0: ("eight",), 9.0: ("nine",),
    10.0: ("ten",), 11.0: ("eleven",), 12.0: ("twelve",), 15.0: ("fifteen",), 20.0: ("twenty",),
    50.0: ("fifty",), 100.0: ("hundred", "a hundred", "one hundred"), 0.0: ("zero", "nought"),
    13.0: ("thirteen",), 14.0: ("fourteen",), 16.0: ("sixteen",), 17.0: ("seventeen",), 18.0: ("eighteen",),
    19.0: ("nineteen",), 30.0: ("thirty",), 40.0: ("forty", "fourty"), 60.0: ("sixty",), 70.0: ("seventy",),
    80.0: ("eighty",), 90.0: ("ninety",), 0.25: ("a quarter", "quarter", "a quarter of a", "quarter of a"),
    0.75: ("three quarters", "three quarters of a"),
})
POINT = Entry("POINT", "a decimal point said as a word: 'one point five metres'", {".": ("point", "dot")})
UNIT = Entry("UNIT", "Avoid.clearance_m: a unit and its metres", {
    1.0: ("m", "metre", "metres", "meter", "meters", "mtr", "mtrs", "mts", "mt"),
    0.01: ("cm", "centimetre", "centimetres", "centimeter", "centimeters", "cms"),
    0.001: ("mm", "millimetre", "millimetres", "millimeter", "millimeters"),
    0.3048: ("ft", "foot", "feet", "feets"), 0.9144: ("yard", "yards", "yd", "yds"),
    0.0254: ("inch", "inches"),
}, slot="clearance_m")
AT_LEAST = Entry("AT_LEAST", "before a distance, adds nothing: the clearance is a minimum anyway", {
    "": ("at least", "a minimum of", "minimum", "no less than", "not less than", "more than", "over",
         "about", "around", "roughly", "approximately", "approx", "a good", "a safe", "some", "a full",
         "minimum of", "a min of", "min", "a minimum", "no closer than", "not closer than", "a solid",
         "at minimum", "a comfortable", "a clear", "an extra", "a further"),
})

# --- actions (Step.action) ------------------------------------------------------------------------

GO = Entry("GO", "a motion verb: with 'to/towards/at' a go_to, with 'through/under' a pass_through", {
    "go": _verb("go", "head", "swim", "move", "drive", "steer", "navigate", "proceed", "travel", "get", "come",
                "cruise", "glide", "motor", "sail", "advance", "manoeuvre", "maneuver", "make your way",
                "make way", "pilot", "make for", "continue", "carry on", "move on", "go on", "run", "pull in", "pull up",
                "pull over", "pull alongside", "position yourself", "place yourself", "put yourself", "park yourself",
                "station yourself", "get yourself", "ease", "duck", "slide", "slip", "squeeze", "pop over", "pop across",
                "pop along", "pop round", "nip", "nip over", "scoot", "zip", "zip over", "dart", "hop", "hop over",
                "dash", "hurry", "rush", "race", "speed", "edge", "inch", "creep", "sneak", "nose", "nose up", "coast",
                "drift", "paddle", "wander", "roll", "zoom", "make it", "work your way", "find your way",
                "wind your way", "weave your way", "pick your way", "feel your way", "shift", "relocate", "amble",
                "meander", "mosey", "trundle", "potter", "scuttle", "journey", "venture",
                "converge", "go over", "move over", "come over", "come across",
                "descend", "ascend", "propel yourself", "take yourself", "move yourself",
                "jet", "motor over", "make tracks", "swing", "swing over", "veer"),
}, slot="action")  # fmt: skip
REACH = Entry("REACH", "a verb that takes its target directly: a go_to", {
    "go_to": _verb("reach", "approach", "find", "locate", "visit", "look for", "search for", "seek",
                   "seek out", "track down", "home in on", "close in on", "aim for", "hunt for",
                   "get to", "go find", "go and find", "arrive at", "target", "go to find", "close on",
                   "come up to", "pay a visit to", "check out", "see", "spot", "meet", "goto", "pick", "choose", "select",
                   "pick out", "single out", "make a beeline for", "beeline for", "beeline to", "zero in on",
                   "go see", "go and see", "come and see", "go visit", "go and visit", "go reach", "go get to",
                   "go locate", "go and locate", "head for", "aim at", "go look for", "go and look for",
                   "go seek", "touch base with", "rendezvous with",
                   "rendezvous at", "link up with", "hook up with", "catch up with", "drop by", "stop by",
                   "swing by", "call at", "drop in on", "show up at", "turn up at", "get close to", "get near",
                   "get next to", "get beside", "get alongside", "position at", "park at", "park next to",
                   "park beside", "park in front of", "line up with", "line up on", "centre on", "center on",
                   "make it to", "get over to", "get yourself to", "get yourself over to"),
}, slot="action")  # fmt: skip
BRING = Entry("BRING", "'bring the vehicle to ...': a go_to", {"go_to": _verb("bring", "take", "send", "guide", "put", "steer",
                                                                    "drive", "pilot", "move", "get", "position",
                                                                    "park", "place", "ease", "nudge")})
STOP = Entry("STOP", "stop: 'stop at X' is a go_to; 'stop' alone closes the mission", {
    "stop": _verb("stop", "halt", "park", "come to a stop", "come to rest", "pull up", "end up", "finish",
                  "settle", "come to a halt", "end", "pull in",
                  "draw up", "come to a standstill", "stand still", "brake", "arrive", "stop dead"),
}, slot="action")
HOLD = Entry("HOLD", "hold / wait: closes the mission ('hold position'); 'wait at X' is a go_to", {
    "hold": _verb("hold", "wait", "stay", "remain", "hover", "loiter", "idle", "pause", "keep station",
                  "hold station", "station keep", "sit", "rest", "hang",
                  "keep still", "keep steady", "stay still", "sit still", "hold still", "sit tight", "stand by",
                  "standby", "hold fast", "hold on", "freeze", "await", "hang around", "hang about", "linger",
                  "stick around", "keep your position", "hold your position", "maintain position",
                  "maintain your position", "hold it", "hold there", "stay there", "keep position", "stationkeep",
                  "keep station there"),
}, slot="action")
# after 'hold / wait / stop' (or alone, after a step): adds nothing; also closes a mission (CLOSE)
CLOSING_TAIL = ("until told otherwise", "until further notice", "for further instructions", "until further instructions",
     "for further orders", "for more instructions", "for instructions", "for orders", "for my signal",
     "for the next command", "for the next instruction", "until i say so", "until you hear from me",
     "until i tell you", "until told", "until instructed", "until told to move", "until called",
     "until the end", "until the end of the mission", "till told otherwise", "til told otherwise",
     "for a few seconds", "for some time", "a few seconds", "for a second", "for a minute", "indefinitely",
     "short", "short of it", "a little short", "just short", "a bit short", "just short of it",
     "a little short of it", "shy of it", "just shy of it", "there for now", "for now", "when you arrive",
     "once you arrive", "on arrival",
     "on the other side", "on the far side", "on the other side of it", "on the far side of it", "beyond it",
     "past it", "the other side", "out the other side", "at the finish", "there until told otherwise", "until done",
     "quietly", "calmly", "motionless", "stationary", "at rest", "in place there", "in that spot",
     "on the spot", "where it is", "by its side", "at its side", "further orders", "further instructions",
     "new orders", "new instructions", "instructions", "orders")
POSITION = Entry("POSITION", "after hold / stay / stop: adds nothing", {
    "": ("position", "your position", "the position", "in place", "still", "station", "there", "here",
         "put", "in position", "where you are", "on station", "steady", "for a moment", "a moment",
         "at it", "by it", "next to it", "in front of it", "beside it", "near it", "close to it",
         "alongside it", "at that point", "at that spot", "right there", "there for a bit", "for a bit",
         "for a while", "a while", "a bit", "there and wait", *CLOSING_TAIL),
})
TIME = Entry("TIME", "a time unit after 'wait (for) N': adds nothing", {
    "": ("seconds", "second", "sec", "secs", "s", "minutes", "minute", "min", "mins", "moments", "moment"),
})
PASS = Entry("PASS", "pass / cross / traverse (a gate): a pass_through", {
    "pass": _verb("pass", "cross", "traverse", "thread", "negotiate", "clear", "transit through", "transit",
                  "make a traverse of", "make a full traverse of", "do a traverse of", "make a pass through",
                  "make a run through", "run through", "shoot through", "squeeze through", "slip through",
                  "thread through", "zip through", "get through", "make it through", "wriggle through",
                  "fit through", "duck through", "duck under", "dive through", "swim under", "pass under",
                  "go under", "go beneath", "go in through", "transverse", "transition through"),
}, slot="action")
TAKE = Entry("TAKE", "take / use / enter (a gate, a tunnel): a pass_through", {
    "pass": _verb("take", "use", "enter", "go into", "penetrate", "go inside", "get into",
                  "make use of"),
}, slot="action")
READ = Entry("READ", "read: a read step (going close enough is part of it)", {
    "read": _verb("read", "read out", "read off", "read aloud", "decipher", "read back", "go read", "go and read",
                  "come read", "go and read out", "scan the letter of", "make out", "go check", "go and check",
                  "take a look at", "have a look at", "look at", "inspect the letter on", "get the letter of",
                  "get the letter from", "fetch the letter of", "recognise", "recognize", "interpret",
                  "transcribe", "retrieve the letter of"),
}, slot="action")
TELL = Entry("TELL", "tell / report / identify (the letter): a read step", {
    "read": (*_verb("tell", "report", "identify", "say", "give", "name", "check", "find out", "note",
                    "record", "let know", "look at", "work out", "figure out", "determine", "confirm", "spell out",
                    "tell back", "announce", "state", "relay", "communicate", "send back", "radio back", "write down",
                    "log", "call out", "shout out", "read me", "inform", "describe"), "let me know", "tell me",
             "tell us", "give me", "report back", "let us know", "i need the letter", "i want the letter",
             "i need to know", "i want to know", "i would like to know", "we need to know", "we want to know",
             "get me", "fetch me", "bring me", "send me"),
}, slot="action")
WH = Entry("WH", "a question word: the object asked about is the target", {
    "which": ("which", "which one", "which of the", "which of", "which ones", "which one of the",
              "which one of"), "what": ("what", "what kind of"),
    "where": ("where", "whereabouts"),
    "colour": ("what colour", "what color", "which colour", "which color", "what colour of", "what color of"),
}, slot="action")

# --- constraints (MissionSpec.avoid) --------------------------------------------------------------

AVOID = Entry("AVOID", "keep clear of what follows (an Avoid for each object)", {
    "avoid": (*_verb("avoid", "dodge", "evade", "stay away from", "keep away from", "stay clear of",
                     "keep clear of", "steer clear of", "stay clear from", "keep clear from", "keep off",
                     "stay off", "steer around", "go around", "go round", "move around", "navigate around",
                     "swim around", "drive around", "detour around", "pass around", "skirt", "skirt around",
                     "bypass", "keep your distance from", "keep a safe distance from", "stay well away from",
                     "keep well away from", "keep well clear of", "stay well clear of", "keep out of the way of",
                     "stay out of the way of", "get around", "work around", "manoeuvre around",
                     "maneuver around", "steer round", "swim round", "move round", "keep distance from",
                     "stay distant from", "keep back from", "stay back from", "circumvent", "go past",
                     "pass by", "sidestep", "swerve around", "route around", "keep safe distance from",
                     "stay away of", "keep away of", "steer away from", "move away from", "keep apart from",
                     "stay apart from", "give way to", "stay off of", "keep off of", "mind", "watch out for",
                     "look out for", "beware of", "beware", "be wary of", "be careful of", "be careful around",
                     "be careful with", "careful of", "careful around", "be mindful of", "steer well clear of",
                     "keep a wide berth from", "keep a wide berth of", "keep a wide berth around",
                     "keep a good distance from", "keep far from", "stay far from", "stay far away from",
                     "keep far away from", "avoid contact with", "avoid any contact with", "shun", "steer wide of",
                     "go wide of", "pass wide of", "keep wide of", "stay wide of", "swing wide of", "swing around",
                     "loop around", "arc around", "curve around", "weave around", "go round the outside of",
                     "give a wide berth to", "give a berth to", "give room to", "give space to", "stay out of",
                     "keep out of", "stay well off", "keep well off", "stay back from", "keep clear off",
                     "stay clear off", "keep well back from", "stay well back from", "keep your distance of",
                     "keep your distance to", "stay a safe distance from", "keep a safe distance of",
                     "stay at a safe distance from", "keep at a safe distance from", "keep at a distance from",
                     "stay at a distance from", "dodge around", "navigate round", "go around the outside of",
                     "give way around", "skirt round", "keep your distance", "evade contact with"),
               "stay away", "keep away", "stay clear", "keep clear", "steer clear", "keep your distance"),
}, slot="avoid")  # fmt: skip
KEEP = Entry("KEEP", "keep / stay + a distance + from: an Avoid with clearance_m", {
    "keep": _verb("keep", "stay", "remain", "maintain", "hold", "leave"),
}, slot="avoid")
CONTACT = Entry("CONTACT", "after not / never / without: an Avoid ('don't touch', 'without hitting')", {
    "contact": _verb("touch", "hit", "bump", "bump into", "collide", "collide with", "crash", "crash into",
                     "strike", "ram", "brush", "graze", "run into", "knock", "smash into", "bang into",
                     "come into contact with", "make contact with", "contact", "scrape", "scratch",
                     "run over", "disturb", "crash against", "bump against", "clip", "nudge", "bash", "smack", "bonk",
                     "thump", "run up against", "foul", "snag", "brush against", "knock into", "bang", "prang",
                     "hit against", "touch against", "make any contact with"),
}, slot="avoid")  # fmt: skip
NEG = Entry("NEG", "a negation: with a contact verb or 'go near', an Avoid", {
    "not": ("not", "no", "never", "without", "do not", "does not", "must not", "should not", "shall not",
            "will not", "can not", "cannot", "do nt", "nor", "don t", "may not", "never ever",
            "under no circumstances", "at no point", "at no time", "try not to", "be careful not to",
            "make sure not to", "make sure you do not", "take care not to", "is forbidden to", "it is forbidden to",
            "forbidden to", "it is not allowed to", "not allowed to", "you are not allowed to", "you may not",
            "is prohibited to", "it is prohibited to", "prohibited to", "you must never", "must never",
            "should never", "do not ever", "at no stage", "on no account", "in no case", "under no condition",
            "under no conditions", "whatever you do do not", "you should not", "you must not", "no touching",
            "mind you do not", "mind not to", "careful not to", "be sure not to", "ensure you do not",
            "ensure that you do not", "make sure that you do not", "without ever",
            "never try to", "refrain from", "please do not", "please never", "do not even"),
}, slot="avoid")
GIVE = Entry("GIVE", "'give X a wide berth': an Avoid", {"give": _verb("give", "leave", "allow")}, slot="avoid")
BERTH = Entry("BERTH", "what 'give X ...' leaves around it", {
    "": ("a wide berth", "a berth", "wide berth", "a wide margin", "plenty of room", "plenty of space",
         "room", "space", "a lot of room", "a lot of space", "lots of room", "lots of space", "a clearance",
         "clearance", "a margin", "some room", "some space", "a big berth", "a large berth", "berth",
         "a safe berth", "a wide birth", "wide birth", "of room", "of space", "of clearance", "of berth",
         "a miss", "a wide miss", "a broad berth", "a generous berth", "a generous margin", "a good berth",
         "ample room", "ample space", "some distance", "a wide clearance", "a healthy margin", "a healthy berth",
         "a decent berth", "a respectful distance", "a respectable distance", "a bit of room", "a bit of space",
         "enough room", "enough space", "a good margin", "a good distance", "a safe distance", "a wide gap"),
}, slot="avoid")
AVOID_AFTER = Entry("AVOID_AFTER", "after an object and 'is/are': an Avoid ('the middle one is off limits')", {
    "": ("off limits", "out of bounds", "to be avoided", "forbidden", "dangerous", "a no go", "no go",
         "not to be touched", "out of limits", "prohibited", "off bounds", "a hazard", "an obstacle",
         "must be avoided", "should be avoided", "to be kept clear of", "not allowed", "banned",
         "must not be touched", "should not be touched", "hazardous", "fragile", "be avoided", "avoided",
         "be kept clear of", "be given a wide berth", "not to be hit", "to be given a wide berth", "a no go zone",
         "no go zones", "a no go area", "keep out", "a keep out zone", "hazards", "obstacles", "to stay away from",
         "to avoid", "one to avoid", "ones to avoid", "not to be approached", "to be left alone", "left alone",
         "be left alone", "not a target", "not targets", "not the target", "not your target", "delicate",
         "to be steered clear of", "be steered clear of", "must be left alone", "must be kept clear of",
         "should be kept clear of", "should be left alone", "to be kept away from", "not to be disturbed",
         "in the way", "an obstruction", "obstructions", "a danger", "dangers", "a no touch zone", "no touch",
         "not to be bumped", "must not be hit", "should not be hit", "must be given a wide berth",
         "off limits to you", "out of bounds for you", "restricted"),
}, slot="avoid")  # fmt: skip
CLEAR_WORD = Entry("CLEAR", "between a distance and 'from/of': adds nothing ('2 m away from', '1 m clear of')", {
    "": ("away", "clear", "off", "back", "distant", "apart", "well away", "well clear", "of clearance",
         "clearance", "of distance", "distance", "of space", "of separation", "separation", "margin",
         "of margin", "away at all times", "or more", "at least", "minimum", "at a minimum", "or further",
         "or farther", "at all times", "wide", "well back", "of room", "of berth", "of buffer", "buffer",
         "of gap", "gap", "min", "at minimum", "at the least", "at the very least", "or so", "around it",
         "of free space", "of safety margin", "safety margin", "of standoff", "standoff"),
})
DISTANCE_NOUN = Entry("DISTANCE_NOUN", "'keep a distance of 2 m from'", {
    "": ("a distance of", "a clearance of", "a gap of", "a margin of", "distance of", "clearance of",
         "a separation of", "a minimum distance of", "a minimum clearance of", "a safety margin of",
         "a safe distance of", "minimum clearance", "minimum distance", "a minimum clearance", "minimum clearance of",
         "minimum distance of", "safety margin", "a safety margin", "a safety distance", "a safety distance of",
         "a buffer of", "a buffer", "buffer", "a safety buffer of", "safety buffer", "a standoff of",
         "a standoff distance of", "standoff", "clearance", "distance", "a gap", "gap", "margin", "separation",
         "a separation", "spacing of", "a spacing of", "a radius of", "min clearance", "min distance",
         "minimum separation", "minimum separation of", "a minimum separation of", "minimum gap of",
         "a minimum gap of", "a buffer zone of", "buffer zone", "a clearance", "the clearance", "the distance",
         "a distance", "a margin", "a spacing"),
})
WITHIN = Entry("WITHIN", "'don't get within 1 m of', 'closer than 1 m to'", {
    "within": ("within", "closer than", "nearer than", "any closer than", "any nearer than", "less than",
               "inside", "too close to", "too near", "too close", "close to", "near", "near to", "nearer to",
               "closer to", "next to", "alongside", "up to", "right up to"),
})

# --- sequencing and clause connectives ----------------------------------------------------------------

SEQ = Entry("SEQ", "the next step follows ('and then', 'after that')", {
    "then": ("then", "and then", "after that", "after this", "afterwards", "afterward", "next", "subsequently",
             "later", "followed by", "finally", "lastly", "and finally", "when done", "when you are done",
             "when finished", "once done", "once there", "from there", "after which", "thereafter", "and next",
             "once you are there", "when you are there", "once you get there", "when you get there",
             "once you have done that", "when you have done that", "once that is done", "once finished",
             "then after that", "and after that", "and afterwards", "secondly", "in the end", "at the end", "last of all", "after doing that", "when that is done",
             "once you reach it", "when you reach it", "and then after that", "following that", "following this",
             "straight after", "right after that", "immediately after", "immediately afterwards", "now",
             "having done that", "having done so", "having done this", "with that done", "that done",
             "that being done", "once complete", "once completed", "when complete", "when completed",
             "upon completion", "after completing that", "after you are done", "after you have done that",
             "following which", "subsequent to that", "then after", "then next", "and after", "after which",
             "next step", "the next step", "final step", "the final step", "last step",
             "the last step", "first step", "the first step", "second step", "the second step", "third step",
             "the third step", "fourth step", "the fourth step", "once through", "once past it",
             "having passed it", "having reached it", "once you have passed it", "when you have passed it",
             "after passing it", "after reaching it", "once you are through", "once through it", "when through",
             "next up", "then finally", "and lastly", "last but not least", "as a last step", "as the last step",
             "as a final step", "to finish", "to finish off", "to finish up", "to wrap up",
             "to round off", "thirdly", "fourthly", "and last", "right after", "soon after", "shortly after",
             "directly after", "directly afterwards", "then immediately", "and then next", "then afterwards",
             "after this is done", "after that is done", "once that is complete", "when that is complete",
             "then once there", "and from there", "and once there", "and when done", "afterwards then",
             "step one", "step 1", "stage one", "stage 1", "part one", "task one", "leg one", "step two", "step 2", "stage two", "stage 2", "part two", "task two", "leg two", "step three", "step 3", "stage three", "stage 3", "part three", "task three", "leg three", "step four", "step 4", "stage four", "stage 4", "part four", "task four", "leg four", "step five", "step 5", "stage five", "stage 5", "part five", "task five", "leg five", "step six", "step 6", "stage six", "stage 6", "part six", "task six", "leg six", "step seven", "step 7", "stage seven", "stage 7", "part seven", "task seven", "leg seven", "step eight", "step 8", "stage eight", "stage 8", "part eight", "task eight", "leg eight"),
}, slot="steps")  # fmt: skip
FIRST = Entry("FIRST", "this step comes first ('first ...', 'but first ...', 'before that ...')", {
    "first": ("first", "first of all", "to start", "to begin", "to start with", "to begin with", "start by",
              "begin by", "before anything else", "before that", "before this", "before doing that",
              "but first", "firstly", "initially", "at first", "first off", "start off by", "to start off",
              "start with", "begin with", "first things first", "first up", "to kick off", "for starters",
              "as a first step", "before all else", "before everything else", "before anything", "first thing",
              "first and foremost", "to start things off", "starting with",
              "beginning with", "first you should", "first you need to", "but before that", "but before this",
              "but first of all", "and first", "before you do that", "before you do", "prior to that",
              "beforehand", "though first", "however first"),
}, slot="steps")  # fmt: skip
BEFORE = Entry("BEFORE", "'before X, Y': Y first, then X", {"before": ("before", "prior to", "ahead of", "until")}, slot="steps")
AFTER = Entry("AFTER", "'once/after X, Y' (X first); 'Y after X' (X first)", {
    "after": ("after", "once", "when", "as soon as", "having", "after you have", "once you have", "when you have",
              "after you", "once you", "when you", "as soon as you have", "as soon as you", "after having",
              "upon", "on"),
}, slot="steps")  # fmt: skip
WHILE = Entry("WHILE", "joins a constraint to the mission ('while', 'as you go')", {
    "while": ("while", "whilst", "as you go", "along the way", "on the way", "at all times", "throughout",
              "as you do so", "while doing so", "while you do", "during", "all the time", "the whole time",
              "on your way", "en route", "as you pass", "meanwhile", "in doing so", "when doing so",
              "all along", "while you go", "as you swim", "as you move", "while moving",
              "while swimming", "while going", "and make sure", "make sure", "be sure", "and be sure",
              "and be careful", "be careful", "careful", "taking care", "and take care", "take care",
              "ensure", "and ensure", "ensuring", "making sure", "being careful", "and remember",
              "remember", "remember to", "whatever you do", "whatever happens", "no matter what",
              "above all", "most importantly", "importantly", "crucially", "and importantly",
              "and crucially", "be careful to", "take care to", "making certain", "make certain",
              "and make certain", "be certain to", "and be certain", "and please", "and oh", "oh and",
              "and also make sure", "also make sure", "additionally", "in addition", "furthermore",
              "moreover", "by the way", "btw", "note that", "please note", "be aware", "heads up", "as you travel", "as you proceed", "as you head there", "as you go there",
              "on the way there", "on your way there", "en route there", "at every point", "the entire time",
              "the whole way", "all the way", "during the mission", "for the whole mission",
              "for the entire mission", "throughout the mission", "during the whole mission",
              "at any point", "at any time"),
}, slot="avoid")  # fmt: skip
WAY_TO = Entry("WAY_TO", "a goal inside a constraint: 'on the way to X', 'to reach X' (a go_to)", {
    "go_to": ("on the way to", "on your way to", "en route to", "as you go to", "as you head to", "to reach",
              "in order to reach", "so as to reach", "to get to", "on the route to", "as you swim to",
              "while going to", "while heading to", "while you go to", "while swimming to", "on the way over to",
              "and reach", "to arrive at", "to go to", "as you make your way to", "when going to",
              "while moving to", "while travelling to", "while traveling to", "on its way to", "towards",
              "toward", "on the path to", "on your path to", "and get to", "to approach", "as you travel to",
              "as you proceed to", "on the road to", "on the journey to", "on your journey to", "as you approach",
              "while approaching", "while you approach", "when approaching", "on approach to", "in approaching",
              "while heading for", "as you head for", "on the way over to the", "heading to", "heading for",
              "going to", "on the trip to", "on your trip to", "while travelling towards",
              "while heading towards", "as you head towards", "on the way towards", "on your way towards"),
}, slot="steps")  # fmt: skip
AND = Entry("AND", "and (also between objects: 'the green post or the black buoy')", {
    "and": ("and", "&", "plus", "as well as", "and also", "also", "along with", "together with", "as well"),
    "or": ("or", "and or", "nor", "or even", "or any"),
})
BUT = Entry("BUT", "but / however", {"but": ("but", "however", "though", "yet", "although", "except", "but do")})
CLOSE = Entry("CLOSE", "a closing clause: adds no step", {
    "": ("done", "that is all", "that is it", "mission complete", "mission accomplished", "the end",
         "end of mission", "finished", "over and out", "nothing else", "that is everything", "and that is all",
         "all done", "job done", "mission over", "you are done", "mission done", "end of task", "task complete",
         "complete", "over", "that completes the mission", "that ends the mission", "the mission is complete",
         "you are finished", "that will be all", "nothing more", "and nothing else", "and that is it",
         "then you are done", "and you are done", "we are done", "end mission", "mission end",
         "finish there", "finish the mission", "end the mission", "stop the mission",
         "the mission ends", "the mission is over", "job complete", "then done",
         "do nothing", "do nothing else", "do nothing more", "nothing further", "no further action",
         "that is the mission", "that is the whole mission", "that is your mission", "that is your task",
         "wrap up", "and wrap up", "call it a day", "the job is done", "you are all done",
         "then you are finished", "end there", "that concludes the mission", "that is the end", "roger", "that should be all", "that will do", "that is enough",
         "all good", "no more steps", "no further steps", "nothing after that", "then nothing",
         "and nothing more", "the mission is done", "the mission is finished", "mission finished",
         "task done", "task finished", "job finished", "that is all for now", "that is it for now",
         "that is all i need", "that is all we need", "nothing else to do", "then you can stop",
         "and you can stop", "you can stop", "you may stop", "that will be it", "that would be it",
         "that would be all", "that should be it", "that is about it", "that is all for today", "and that will be it",
         "and that will be all", "that is the lot", "that is all folks", "and that is the mission", "end of the mission",
         "end of the task", "that is the task", "then the mission is complete", "and the mission is complete",
         "mission ends", "mission is complete", "job is done", "and you are finished", "then we are done", "then that is it", "after that you are done", *CLOSING_TAIL),
})

# --- the rest of a noun phrase ----------------------------------------------------------------

DET = Entry("DET", "a definite determiner: one object", {
    "the": ("the", "this", "that", "these", "those", "your", "its", "teh", "th", "tha", "da", "thee", "hte")})
INDEF = Entry("INDEF", "an indefinite article: any one object (in an avoid: every one)", {"a": ("a", "an", "some")})
QUANT = Entry("QUANT", "a quantifier: every matching object (Avoid.every)", {
    "every": ("any", "all", "every", "each", "both", "all the", "all of the", "each of the", "any of the",
              "every single", "none of the", "any one of the", "each and every", "all of", "any of",
              "each of", "every one of the", "all those", "all these", "any single", "anything that is a",
              "anything that is an", "anything that is", "any object that is a", "everything that is a",
              "any kind of", "any sort of", "any type of", "any and all", "every last", "all kinds of",
              "anything resembling a", "anything like a", "anything looking like a", "all of those",
              "each one of the", "every one of", "each one of", "none of"),
}, slot="every")
ONE = Entry("ONE", "'one / ones': the kind of the object named just before", {
    False: ("one",), True: ("ones",)})
OTHER = Entry("OTHER", "'the other ones / the others': every other object of that kind", {
    True: ("others", "the others", "the other ones", "the rest", "the remaining ones", "any others"),
    False: ("other", "another", "remaining", "the other"),
})
PRON = Entry("PRON", "'it / there': the object named before (a question's answer, the last target)", {
    "it": ("it", "there", "them", "that one", "this one", "the same one", "here", "that spot", "that point",
           "that place", "its location", "where it is", "that location", "the one you found", "the answer",
           "the same", "that board", "that buoy", "that pillar", "that gate", "that sign", "that post",
           "him", "her", "it directly", "thereto", "that one there", "the one there",
           "that target", "this target", "that object", "the object", "the thing", "that thing", "the same thing"),
})  # fmt: skip
SELF = Entry("SELF", "the vehicle itself: 'you', 'the vehicle', 'from the start'", {
    "": ("you", "yourself", "me", "us", "vehicle", "the vehicle", "robot", "the robot", "rov", "the rov", "auv",
         "the auv", "sub", "the sub", "submarine", "the submarine", "uuv", "the uuv", "the craft", "drone",
         "the drone", "we", "our vehicle", "your vehicle", "the start", "start", "the starting point",
         "where you start", "where you started", "where you are", "your start", "your starting position",
         "the start point", "our position", "your position", "the camera", "the boat", "ourselves",
         "the vehicle s", "your own", "u", "ya", "yourselves", "the bot", "bot", "the unit", "the machine",
         "the platform", "our robot", "my robot", "my vehicle", "our sub", "my sub", "the rov s", "her", "him",
         "your camera", "the starting position", "the start position", "the beginning", "home position"),
})  # fmt: skip
TO = Entry("TO", "a preposition of a go_to's goal", {
    "to": ("to", "towards", "toward", "for", "at", "over to", "up to", "on to", "onto", "as far as",
           "right up to", "straight to", "directly to", "all the way to", "near", "close to", "next to",
           "beside", "alongside", "by", "in front of", "right in front of", "up close to", "close by",
           "adjacent to", "near to", "nearby", "over", "up against", "into contact with", "right next to",
           "just in front of", "just next to", "close up to", "right by", "in", "till", "til", "upto",
           "across to", "down to", "back to", "right to", "directly in front of", "facing", "opposite",
           "before", "against", "beside of", "to within reach of", "within reach of",
           "over by", "unto", "too", "short of", "just short of", "a little short of", "a bit short of", "shy of",
           "just shy of", "up beside", "in beside", "over beside", "round to", "along to", "out to",
           "on over to", "right up against", "as close as you can to", "as close as possible to",
           "as near as you can to", "as near as possible to", "in close to", "up next to", "right beside",
           "up alongside", "in next to", "over next to", "close up beside", "near enough to", "close enough to",
           "within a metre of", "within a meter of", "just before", "right before", "towards the front of",
           "to the front of", "the front of", "up close with", "level with", "abreast of", "in line with",
           "until you reach", "until you are at", "until you get to", "till you reach", "over towards", "over toward",
           "across towards", "on towards", "on toward"),
})  # fmt: skip
THROUGH = Entry("THROUGH", "a preposition of a pass_through", {
    "through": ("through", "thru", "under", "underneath", "beneath", "into", "in through", "right through",
                "straight through", "all the way through", "in between", "across", "between", "inside",
                "in and out of", "in and through", "threw", "trough", "throught", "though the", "in one end of",
                "in at one end of", "into one end of", "through the middle of", "through the centre of",
                "through the center of", "right through the middle of", "the length of", "the whole length of",
                "along the inside of", "under and through", "thro", "in through the", "straight under",
                "right under", "through the inside of", "through the opening of", "through the gap in",
                "the inside of", "all the way under", "clean through"),
    "via": ("via", "by way of", "passing through", "going through", "by going through", "by passing through"),
})  # fmt: skip
THROUGH_TAIL = Entry("THROUGH_TAIL", "after a gate: it is passed through ('run the tunnel end to end')", {
    "": ("end to end", "from end to end", "from one end to the other", "and out the other side", "and out the other end",
         "out the other side", "out the other end", "and out the other", "out the far side", "out the far end",
         "and out the far side", "and out the far end", "and out", "to the other side", "through to the other side",
         "and come out the other side", "and come out on the other side", "and come out at the far end",
         "and come out at the other end", "and come out the far end", "and exit on the other side",
         "and exit the other side", "and exit at the far end", "and stop on the other side", "and stop on the far side",
         "and stop at the far end", "and emerge on the other side", "and emerge at the far end", "and emerge",
         "and out again", "to get to the other side", "lengthwise",
         "from one side to the other", "from side to side", "to the far side", "to the other end", "to the far end",
         "and come out the other end", "and out of the other side", "out of the other side", "out of the other end",
         "and exit", "and come out", "and come out again", "all the way along"),
})  # fmt: skip
AROUND = Entry("AROUND", "after a motion verb: an Avoid ('swim around X')", {"": ("around", "round", "past", "clear of", "away from")})
ADV = Entry("ADV", "manner words inside a verb phrase: add nothing", {
    "": ("over", "up", "straight", "directly", "slowly", "carefully", "quickly", "gently", "safely",
         "all the way", "on over", "along", "ahead", "forward to", "fast", "steadily", "cautiously", "again",
         "immediately", "then", "now", "head on", "smoothly", "calmly", "precisely", "exactly", "just",
         "yourself", "itself", "across", "out", "around to", "round to", "swiftly", "your way", "its way", "the way",
         "very", "nice and easy", "nice and slow", "nice and slowly", "nice and gently", "take it slow",
         "take it easy", "easy", "easy does it", "slow", "slowly but surely", "at low speed", "at a slow speed",
         "at slow speed", "with care", "in one go", "when you get a sec", "when you get a chance", "when you can",
         "when ready", "when you are ready", "in your own time", "at your own pace", "no rush", "no hurry",
         "in advance", "gingerly", "bit by bit", "step by step", "little by little", "softly", "at a gentle pace",
         "at a steady pace", "steady", "as quickly as you can", "as soon as possible", "as soon as you can",
         "right now", "straight away", "straightaway", "promptly", "real quick", "quick", "kind of",
         "sort of", "a little", "a bit", "some more", "nicely", "properly",
         "all the way over", "right over", "over there", "alone", "by yourself", "on your own", "autonomously",
         "at a safe speed", "at a sensible speed", "out loud", "loud and clear", "with caution", "in a straight line", "in a line",
         "without delay", "without stopping", "nonstop", "directly over", "just about", "a little bit",
         "a tiny bit", "safe and sound", "safely please", "when you are able", "when possible", "if you can"),
})  # fmt: skip
OF = Entry("OF", "of / from (a distance from an object)", {
    "of": ("of", "from", "to", "off", "with", "fro", "frm", "form", "between you and", "between yourself and", "between the vehicle and",
           "around", "round", "of the", "about", "away from", "clear of", "relative to", "towards", "toward"),
})  # fmt: skip
ON = Entry("ON", "on / to / at (a side phrase: 'on the left', 'to the right')", {
    "on": ("on", "to", "at", "towards", "toward", "in", "over on", "over to", "off to", "out on", "over at",
           "out to", "all the way on", "all the way to", "way over on", "way to", "over towards"),
})
FROM = Entry("FROM", "from (an ordinal's side: 'second from the left')", {"from": ("from", "fro", "frm", "along from", "over from", "across from", "counting in from", "counting from", "in from", "counted from", "starting from")})
IN_MIDDLE = Entry("IN_MIDDLE", "a phrase that says the middle one", {
    "middle": ("in the middle", "in the centre", "in the center", "at the centre", "at the center",
               "at the middle", "in the middle of the row", "in the centre of the row", "in the middle one",
               "in the middle position", "at the centre position", "in between the others",
               "between the others", "between the other two", "in between the other two",
               "in the middle of them", "in the middle of the others", "in the centre of the group",
               "in the center of the group", "in the middle of the group"),
}, slot="rank")  # fmt: skip
REL = Entry("REL", "a relative pronoun: 'the pillar that is farthest from you'", {
    "that": ("that", "which", "who", "located",
             "standing", "sitting", "placed", "positioned", "floating", "lying", "situated", "that lies",
             "that stands", "that sits", "which lies", "which stands"),
})  # fmt: skip
AUX = Entry("AUX", "copulas and auxiliaries: add nothing", {
    "is": ("is", "are", "am", "be", "being", "was", "were", "does", "do", "did", "has been", "have", "has", "had",
           "is it", "are they", "s", "been", "have been", "had been", "have got", "has got", "had got", "seems", "seems to be", "looks",
           "looks to be", "appears to be", "happens to be", "happen to be", "stands", "stand", "sits", "lies",
           "is located", "are located", "is positioned", "are positioned", "is situated", "are situated",
           "is placed", "are placed", "is found", "is standing", "is sitting", "is floating", "are floating", "would be", "will be", "should be",
           "must be", "is meant to be", "is supposed to be"),
})
AHEAD = Entry("AHEAD", "after an object: adds nothing ('the board in front of you')", {
    "": ("in front of you", "ahead of you", "ahead", "in front", "straight ahead", "in view",
         "you can see", "you see", "that you can see", "that you see", "in front of the vehicle",
         "ahead of the vehicle", "in the tank", "in the water", "nearby", "over there", "out there",
         "in the pool", "that is in front of you", "right in front of you", "directly ahead",
         "dead ahead", "in sight", "visible", "you will see", "you will find", "you find", "there",
         "in the scene", "in the area", "on the course", "of the course", "of them", "of the group",
         "of the row", "in the row", "in the group", "in the line", "of the line", "of all", "of those",
         "of them all", "among them", "again", "as well", "too", "once more", "out there in the tank", "in this tank",
         "in the tank there", "in the pool there", "down there", "over yonder", "yonder", "in the distance",
         "in the scene in front of you", "that you can see ahead", "you can see ahead", "in your view",
         "in your field of view", "in front of the camera", "on camera", "on the camera", "on your camera",
         "in the picture", "in the image", "in the camera view", "you are facing", "you face", "facing you",
         "that you are facing", "ahead of us", "in front of us", "near you", "near us",
         "around you", "around here", "close by", "nearby there", "of the lot", "of the bunch",
         "of all of them",
         "among all", "among them all", "amongst them", "of those ones", "of these", "of all the ones",
         "out of them", "out of them all", "out of all of them"),
})  # fmt: skip
TARGET = Entry("TARGET", "'Target: pillar.', 'your goal is the red buoy': a go_to", {
    "go_to": ("target", "goal", "destination", "objective", "the target", "your target", "your goal",
              "the goal", "your destination", "the destination", "your objective", "the objective",
              "target is", "the task is to reach", "your job is to reach", "next target", "next goal",
              "the next target", "first target", "final target", "final destination", "waypoint", "your first target",
              "your next target", "your final target", "your final destination", "the final destination",
              "your first destination", "the first destination", "your next destination", "the next destination",
              "first destination", "next destination", "first waypoint", "next waypoint", "your waypoint",
              "the waypoint", "your aim", "the aim", "aim", "target object", "the target object"),
})  # fmt: skip
COLOURED = Entry("COLOURED", "after a colour: adds nothing ('the red coloured buoy')", {
    "": ("coloured", "colored", "in colour", "in color", "painted", "ish", "colour", "color", "in the colour",
         "in the color", "tinted", "shaded", "hued", "coloured in", "colored in"),
})
INFINITIVE = Entry("INFINITIVE", "'to' before a verb, and modal verbs: add nothing", {
    "": ("to", "should", "must", "need to", "have to", "has to", "will", "shall", "would", "could", "can",
         "may", "might", "are to", "is to", "are going to", "going to", "gonna", "wanna", "want to",
         "need you to", "are supposed to", "ought to", "had better", "better", "got to", "gotta",
         "please try to", "try to", "try and", "have got to", "has got to", "you have got to",
         "we have got to", "are required to", "is required to", "are asked to", "is asked to", "are expected to",
         "is expected to", "are meant to", "is meant to", "should now", "must now", "will now", "now need to",
         "now have to", "please go ahead and", "be able to", "i want to",
         "we want to", "i need to", "we need to", "needs to", "has to", "wants to", "would like to",
         "let us now", "please now", "you are to", "you are going to", "you will need to",
         "you should now", "you must now", "you are required to"),
})  # fmt: skip

MOVES = Entry("MOVES", "a motion verb that, with an object right after it, moves that object: refused", {
    "": _verb("move", "shift", "roll", "slide", "relocate", "drag", "carry", "steer", "drive", "haul", "nudge",
              "reposition", "lift", "raise", "lower", "rotate", "spin", "turn", "flip", "bring", "take"),
})
UNSUPPORTED = Entry("UNSUPPORTED", "what the vehicle cannot do, though its words are known: the mission is refused, naming it", {
    "": ("pick up", "pick it up", "pick them up", "lift up", "take a photo", "take a picture", "take a photograph",
         "take photos", "take pictures", "take a sample", "take a video", "bring back", "bring it back",
         "bring them back", "come back", "go back", "head back", "swim back", "move back", "get back", "at once",
         "at the same time", "all at once", "both at once", "in parallel", "simultaneously", "repeatedly",
         "continuously", "continually", "constantly", "endlessly", "alternately", "randomly", "periodically",
         "again and again", "over and over", "back and forth", "to and fro", "up and down", "in circles",
         "in a circle", "around and around", "round and round", "turn around", "turn round", "vertically",
         "horizontally", "laterally", "diagonally", "manually", "two places", "both places", "every time"),
})
THING = Entry("THING", "a vague object noun: after a kind it adds nothing ('the ball thing'), alone it is 'one'", {
    "": ("thing", "things", "object", "objects", "item", "items", "thingy", "thingie", "structure", "structures",
         "target object", "target objects", "shape", "shapes", "marker thing", "fixture", "fixtures"),
})
GROUP = Entry("GROUP", "'the row of buoys', 'the three pillars': the objects among which one is chosen", {
    "": ("row of", "line of", "group of", "set of", "cluster of", "bunch of", "collection of", "pair of", "trio of",
         "array of", "series of", "string of", "line up of", "lineup of", "two", "three", "four", "five", "six",
         "few", "several", "many", "various", "rows of", "lines of", "groups of"),
})
AMONG = Entry("AMONG", "'of / among / out of the buoys on the left, go to ...': the group the next object is in", {
    "": ("among", "amongst", "out of", "out of all", "out of all of", "from among", "among all", "amongst all",
         "considering", "in the group of", "from the set of"),
})
WHICHEVER = Entry("WHICHEVER", "'whichever buoy is nearest': the object the clause that follows picks", {
    "": ("whichever", "whatever", "whichever one", "whatever one", "whichsoever"),
})
GOAL_PRED = Entry("GOAL_PRED", "'the red buoy is your destination', 'X is the one we want': a go_to", {
    "": ("the target", "your target", "your destination", "the destination", "the goal", "your goal",
         "the one we want", "the one you want", "the one i want", "where i want you", "where i want you to go",
         "where you should go", "where you need to go", "where you are going", "where we are going",
         "the letter you want", "the letter we want", "the one to go to", "the one you are looking for",
         "the one we are looking for", "what you are looking for", "what we want", "the objective",
         "your objective", "the next target", "your first target", "your next target", "the one to visit", "the one to find", "the one to reach",
         "our target", "our goal", "our destination", "the place to go", "your aim", "the aim",
         "the board you want", "the buoy you want", "the pillar you want", "the gate you want",
         "the sign you want", "the post you want", "the one we need", "the one you need",
         "the letter to look for", "the letter you are looking for", "the letter we are looking for",
         "the one that matters", "where you want to be", "where you need to be",
         "where you should be", "where i need you", "where we need you", "where we want you"),
})
TAIL_ALL = Entry("TAIL_ALL", "after objects to avoid: every one of them ('avoid the buoys, all of them')", {
    "": ("all of them", "every one of them", "each of them", "each one of them", "both of them", "every last one",
         "every single one", "the lot", "all of those", "any of them", "every one", "each one", "all of the ones",
         "none of them", "all of these", "every one of those", "all those ones", "all of em", "all of it",
         "every last one of them", "each and every one", "each and every one of them", "all", "each", "both"),
})

# --- words that carry nothing ---------------------------------------------------------------------

FILLER = Entry("FILLER", "politeness and chat around a mission: dropped", {
    "": ("please", "pls", "plz", "plse", "kindly", "thanks", "thank you", "thank u", "thx", "thnx", "thanx",
         "ty", "cheers", "hey", "hi", "hello", "ok", "okay", "alright", "all right", "um", "umm", "uh", "er",
         "erm", "hmm", "so", "maybe", "perhaps", "could you", "can you", "would you", "will you",
         "could you please", "can you please", "would you please", "i would like you to", "i want you to",
         "i need you to", "i would like the vehicle to", "i want the vehicle to", "let us", "let s",
         "your task is to", "your mission is to", "the mission is to", "the task is to", "mission", "task",
         "go ahead and", "if possible", "if you can", "for me", "right away", "asap", "robot", "buddy",
         "mate", "friend", "dear", "well", "oh", "sir", "captain", "now then", "next up", "job",
         "your job is to", "i would like", "we need you to", "we want you to", "i d like you to",
         "the vehicle should", "the robot should", "you should", "you must", "you need to", "you have to",
         "you will", "you can", "you could", "please could you", "would you mind", "do you mind",
         "be so kind as to", "be a dear and", "quick", "quickly now", "kindly please", "in that order",
         "in this order", "in order", "one after the other", "one by one", "in sequence", "and stop there",
         "yeah", "yes", "sure", "great", "good", "nice", "awesome", "cool", "lol", "pretty please",
         "many thanks", "thanks a lot", "thank you very much", "much appreciated", "appreciated",
         "simply", "only", "actually", "really", "please do",
         "like", "basically", "ok so", "so basically", "i think", "i guess", "i believe", "i reckon", "i suppose",
         "we think", "i want", "i need", "i would like", "we need", "we want", "i want you", "i need you",
         "would you kindly", "be so good as to", "kindly be so good as to", "would you be so good as to",
         "would you be able to", "are you able to", "could you be so kind as to", "would you be so kind as to",
         "any chance you could", "any chance you can", "is there any chance you could", "is it possible to",
         "is it possible for you to", "would it be possible to", "would it be possible for you to",
         "could you possibly", "can you possibly", "do you think you could", "do you think you can", "how about",
         "what about", "how about you", "why not", "why do not you", "can i ask you to", "may i ask you to",
         "i was wondering if you could", "i wonder if you could", "if you could", "if you would",
         "if you would not mind", "if you do not mind", "if you please", "many thanks in advance",
         "thanks in advance", "thank you in advance", "good morning", "morning", "good afternoon", "afternoon",
         "good evening", "evening", "good day", "today", "this morning", "this afternoon", "tonight", "right then",
         "alright then", "okay then", "ok then", "listen up", "listen", "look", "hey there", "hi there",
         "hello there", "greetings", "sorry", "sorry to bother you", "sorry to bother you again", "excuse me",
         "apologies", "pardon", "cheers mate", "ta", "can u", "could u", "would u", "will u", "pls can you",
         "time to", "it is time to", "now it is time to", "your next task is to", "next you need to",
         "next you should", "your next job is to", "the plan is to", "here is the plan", "here is what i need",
         "here is what i want", "here is the mission", "here is your mission", "here is your task",
         "your mission", "your task", "your job", "the job is to", "the goal is to", "the aim is to",
         "your aim is to", "your objective is to", "the objective is to", "your goal is to",
         "what i need is for you to", "what i would like is for you to", "what i want is for you to",
         "what we need is for you to", "what we want is for you to", "all i need is for you to",
         "all i want is for you to", "all you need to do is", "all you have to do is", "what you need to do is",
         "what i would like is", "what i want is", "team", "guys", "folks", "everyone", "everybody",
         "i would love for you to", "i would appreciate it if you could",
         "if so", "if it is", "if yes", "if there is one", "if there is", "if you see it", "if you can see it",
         "if you find it", "if you can find it", "if that is the case", "if it is there", "if present",
         "if it exists", "if you spot it", "in that case", "any idea", "any idea of", "i wonder",
         "i mean", "i meant", "or rather", "sorry i mean", "that is to say", "then in that case", "just", "okie", "yep", "yup",
         "hiya", "yo", "dude", "bro", "pal", "champ", "off you go", "away you go", "here we go", "come on",
         "do you see", "can you see", "could you see", "do you spot", "can you spot", "have you seen",
         "do you know", "did you see", "i see", "we see", "so now", "and now", "now please", "for us",
         "on my mark", "on my command", "when i say go", "once more", "one more thing", "oh", "ah", "aha",
         "hm", "uhm", "well then", "ok now", "okay now", "alright now", "right now then", "so then",
         "anyway", "anyways", "then please", "please then", "if you would be so kind", "kind regards",
         "best regards", "regards", "much obliged", "ta very much", "appreciate it", "i appreciate it",
         "that would be great", "that would be lovely", "would be great", "would be appreciated",
         "lovely", "brilliant", "perfect", "excellent", "wonderful", "fantastic", "splendid",
         "in this exercise", "for this run", "for this test", "on this run", "this time", "for today",
         "as discussed", "as planned", "as briefed", "as agreed", "as usual", "like before", "like last time"),
})  # fmt: skip

PUNCT = Entry("PUNCT", "punctuation that ends a clause", {
    ".": (".",), ",": (",",), ";": (";",), ":": (":",), "!": ("!",), "?": ("?",)})

ENTRIES: tuple[Entry, ...] = (
    KIND, COLOUR, RANK, SIDE, ORDINAL, LETTER, MARKED, LETTER_TAIL, NUMBER, UNIT, AT_LEAST,
    GO, REACH, BRING, STOP, HOLD, POSITION, TIME, PASS, TAKE, READ, TELL, WH,
    AVOID, KEEP, CONTACT, NEG, GIVE, BERTH, AVOID_AFTER, CLEAR_WORD, DISTANCE_NOUN, WITHIN,
    SEQ, FIRST, BEFORE, AFTER, WHILE, WAY_TO, AND, BUT, CLOSE,
    DET, INDEF, QUANT, ONE, OTHER, PRON, SELF, TO, THROUGH, AROUND, ADV, OF, ON, FROM, IN_MIDDLE, REL, AUX,
    AHEAD, TARGET, COLOURED, INFINITIVE, MOVES, UNSUPPORTED, POINT, THROUGH_TAIL, THING, GROUP, AMONG, WHICHEVER, GOAL_PRED, TAIL_ALL,
    FILLER, PUNCT,
)  # fmt: skip

# The categories an unknown word may be read as a typo of (`grammar.Speller`): what a mission says and
# the words that join it. Never the words that are dropped (fillers, manner words, closings): a typo
# read as one of those would silently swallow a word that may have mattered.
CORRECTABLE: tuple[Entry, ...] = (
    KIND, COLOUR, RANK, SIDE, ORDINAL, LETTER, MARKED, NUMBER, UNIT, GO, REACH, BRING, STOP, HOLD, PASS, TAKE,
    READ, TELL, WH, AVOID, KEEP, CONTACT, NEG, GIVE, SEQ, FIRST, BEFORE, AFTER, WHILE, AND, BUT, DET, QUANT, PRON,
    SELF, TO, THROUGH, OF, ON, FROM, REL, AUX, INFINITIVE, ONE, OTHER,
)  # fmt: skip
MIN_CORRECTABLE = 3  # letters: 'frm' is 'from'; shorter words are never corrected


def index(entries: Iterable[Entry] = ENTRIES) -> dict[tuple[str, ...], dict[str, Any]]:
    """phrase (as words) -> {category: value}. A phrase may have several categories ('first')."""
    out: dict[tuple[str, ...], dict[str, Any]] = {}
    for e in entries:
        for value, phrases in e.words.items():
            for p in phrases:
                out.setdefault(tuple(p.split()), {}).setdefault(e.category, value)
    return out


def correctable_words() -> dict[str, tuple[str, ...]]:
    """Single words a typo may be corrected to (MIN_CORRECTABLE+ letters), mapped to their phrase."""
    out: dict[str, tuple[str, ...]] = {}
    for e in CORRECTABLE:
        for phrases in e.words.values():
            for p in phrases:
                if " " not in p and len(p) >= MIN_CORRECTABLE and p.isascii() and p.isalpha():
                    out[p] = (p,)
    return out


def markdown() -> str:
    """LEXICON.md: every category with its values and phrases."""
    lines = [
        "# Mission lexicon",
        "",
        "Generated from `services/heuristic_vlm/lexicon.py` by `python -m services.heuristic_vlm.lexicon`;",
        "`tests/heuristic_vlm/test_grammar.py` checks that this file matches the code. The grammar",
        "(`services/heuristic_vlm/grammar.py`) reads a mission as a sequence of these categories; a word",
        "in none of them is unknown, and the mission is refused naming it (unless the word sits in a sentence",
        "that names nothing a mission is made of and could be no command: that sentence is set aside, and",
        "the plan's reasoning says so). Phrases of several words are",
        "matched longest first. An unknown word that is no English word (the English dictionary of",
        "`pyspellchecker`) and is close to one word of the categories "
        + ", ".join(f"`{e.category}`" for e in CORRECTABLE)
        + " (one edit - a letter added, dropped, changed, or two swapped - for words of up to six letters, two",
        "for longer ones with the first letter kept; `rapidfuzz`'s OSA distance) is read as that word, when no",
        "other word of another meaning is as close; words of",
        f"fewer than {MIN_CORRECTABLE} letters are never corrected, nor real words ('sing' is not 'sign').",
        "An English adverb in -ly (the stem is an English word: 'gently', 'steadily') is a manner word (`ADV`).",
        "",
    ]
    for e in ENTRIES:
        slot = f" (slot `{e.slot}`)" if e.slot else ""
        lines += [f"## `{e.category}`{slot}", "", e.doc[0].upper() + e.doc[1:] + ".", "", "| value | phrases |",
                  "|---|---|"]  # fmt: skip
        for value, phrases in e.words.items():
            shown = "/".join(str(v) for v in value) if isinstance(value, tuple) else str(value)
            cell = ", ".join(p.replace("|", "\\|") for p in phrases)
            lines.append(f"| `{shown}` | {cell} |" if shown else f"| | {cell} |")
        lines.append("")
    return "\n".join(lines)


LEXICON_MD = Path(__file__).with_name("LEXICON.md")


def main() -> None:
    LEXICON_MD.write_text(markdown())
    print(f"wrote {LEXICON_MD}")


if __name__ == "__main__":
    main()
