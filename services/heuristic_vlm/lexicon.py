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
        forms.extend(irregular.get(head, ()))
        out.extend(f + tail for f in dict.fromkeys(forms) if f != "left")  # 'left' is a side, never 'leave'
    return tuple(dict.fromkeys(out))


# --- the slots of a target ----------------------------------------------------------------------

KIND = Entry("KIND", "the kind of object (TargetRef.kind); a plural says 'every' in an avoid", {
    ("pillar", False): ("pillar", "post", "column", "pole", "pile", "piling", "pylon", "stake", "piller", "pilar"),
    ("pillar", True): ("pillars", "posts", "columns", "poles", "piles", "pilings", "pylons", "stakes", "pillers"),
    ("buoy", False): ("buoy", "bouy", "bouey", "ball", "sphere", "float", "orb", "marker", "marker buoy",
                      "marker ball"),
    ("buoy", True): ("buoys", "bouys", "balls", "spheres", "floats", "orbs", "markers", "marker buoys"),
    ("board", False): ("board", "sign", "signboard", "sign board", "panel", "placard", "plate", "plaque",
                       "letter board", "sign post", "signpost"),
    ("board", True): ("boards", "signs", "signboards", "sign boards", "panels", "placards", "plates", "plaques",
                      "letter boards"),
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
                 "far away", "farthest away", "furthest away", "last", "far off", "distant"),
    "leftmost": ("leftmost", "left most", "far left", "extreme left", "furthest left", "farthest left",
                 "most left", "left hand most"),
    "rightmost": ("rightmost", "right most", "far right", "extreme right", "furthest right", "farthest right",
                  "most right", "right hand most"),
    "middle": ("middle", "centre", "center", "central", "centremost", "centermost", "midmost", "mid",
               "in between", "between", "middlemost", "center most", "centre most"),
}, slot="rank")  # fmt: skip

SIDE = Entry("SIDE", "TargetRef.side (or, with no superlative, the left-most / right-most): as the vehicle sees it", {
    "left": ("left", "left hand", "lefthand", "port", "left side", "left hand side", "port side"),
    "right": ("right", "right hand", "righthand", "starboard", "right side", "right hand side", "starboard side"),
}, slot="side")

ORDINAL = Entry("ORDINAL", "TargetRef.ordinal, with a rank: 'second from the left', 'second-closest'", {
    1: ("first", "1st"), 2: ("second", "2nd", "seccond", "secnd"), 3: ("third", "3rd", "thrid"),
    4: ("fourth", "4th"), 5: ("fifth", "5th"), 6: ("sixth", "6th"), 7: ("seventh", "7th"), 8: ("eighth", "8th"),
    9: ("ninth", "9th"),
}, slot="ordinal")

LETTER = Entry("LETTER_NOUN", "the noun of a board's letter (TargetRef.letter is a single character A-Z)", {
    "letter": ("letter", "letters", "character", "characters", "symbol", "glyph", "the letter", "capital letter",
               "capital"),
})

MARKED = Entry("MARKED", "introduces a board's letter: 'marked A', 'with a K on it', 'that shows Z'", {
    "marked": ("marked", "marked with", "labeled", "labelled", "labeled with", "labelled with", "tagged",
               "showing", "shows", "show", "displaying", "displays", "display", "bearing", "bears", "bear",
               "has", "have", "having", "carrying", "carries", "reads", "reading", "says", "saying",
               "printed with", "painted with", "lettered", "with"),
})
LETTER_TAIL = Entry("LETTER_TAIL", "after a letter, adds nothing: 'with a Q painted on it'", {
    "": ("on it", "painted on it", "written on it", "printed on it", "on its face", "on the front", "on them",
         "painted", "written", "printed", "on", "shown", "displayed", "drawn", "drawn on it", "shown on it"),
})

NUMBER = Entry("NUMBER", "a number of a distance (digits too: 1.5, 1,5)", {
    0.5: ("half", "half a", "a half", "half of a"), 1.0: ("one",), 1.5: ("one and a half", "1 and a half"),
    2.0: ("two", "a couple of", "couple of"), 2.5: ("two and a half", "2 and a half"), 3.0: ("three",),
    4.0: ("four",), 5.0: ("five",), 6.0: ("six",), 7.0: ("seven",), 8.0: ("eight",), 9.0: ("nine",),
    10.0: ("ten",), 11.0: ("eleven",), 12.0: ("twelve",), 15.0: ("fifteen",), 20.0: ("twenty",),
    50.0: ("fifty",), 100.0: ("hundred", "a hundred", "one hundred"),
})
UNIT = Entry("UNIT", "Avoid.clearance_m: a unit and its metres", {
    1.0: ("m", "metre", "metres", "meter", "meters", "mtr", "mtrs", "mts", "mt"),
    0.01: ("cm", "centimetre", "centimetres", "centimeter", "centimeters", "cms"),
    0.001: ("mm", "millimetre", "millimetres", "millimeter", "millimeters"),
    0.3048: ("ft", "foot", "feet"), 0.9144: ("yard", "yards", "yd", "yds"),
}, slot="clearance_m")
AT_LEAST = Entry("AT_LEAST", "before a distance, adds nothing: the clearance is a minimum anyway", {
    "": ("at least", "a minimum of", "minimum", "no less than", "not less than", "more than", "over",
         "about", "around", "roughly", "approximately", "approx", "a good", "a safe", "some", "a full"),
})

# --- actions (Step.action) ------------------------------------------------------------------------

GO = Entry("GO", "a motion verb: with 'to/towards/at' a go_to, with 'through/under' a pass_through", {
    "go": _verb("go", "head", "swim", "move", "drive", "steer", "navigate", "proceed", "travel", "get", "come",
                "cruise", "glide", "motor", "sail", "advance", "manoeuvre", "maneuver", "make your way",
                "make way", "pilot", "make for", "continue", "carry on", "move on", "go on", "transit", "run"),
}, slot="action")  # fmt: skip
REACH = Entry("REACH", "a verb that takes its target directly: a go_to", {
    "go_to": _verb("reach", "approach", "find", "locate", "visit", "look for", "search for", "seek",
                   "seek out", "track down", "home in on", "close in on", "aim for", "hunt for",
                   "get to", "go find", "go and find", "arrive at", "target", "go to find", "close on",
                   "come up to", "pay a visit to", "check out", "see", "spot", "meet", "goto"),
}, slot="action")  # fmt: skip
BRING = Entry("BRING", "'bring the vehicle to ...': a go_to", {"go_to": _verb("bring", "take", "send", "guide", "put")})
STOP = Entry("STOP", "stop: 'stop at X' is a go_to; 'stop' alone closes the mission", {
    "stop": _verb("stop", "halt", "park", "come to a stop", "come to rest", "pull up", "end up", "finish",
                  "settle", "come to a halt", "end"),
}, slot="action")
HOLD = Entry("HOLD", "hold / wait: closes the mission ('hold position'); 'wait at X' is a go_to", {
    "hold": _verb("hold", "wait", "stay", "remain", "hover", "loiter", "idle", "pause", "keep station",
                  "hold station", "station keep", "sit", "rest", "hang"),
}, slot="action")
POSITION = Entry("POSITION", "after hold / stay / stop: adds nothing", {
    "": ("position", "your position", "the position", "in place", "still", "station", "there", "here",
         "put", "in position", "where you are", "on station", "steady", "for a moment", "a moment",
         "at it", "by it", "next to it", "in front of it", "beside it", "near it", "close to it",
         "alongside it", "at that point", "at that spot", "right there", "there for a bit", "for a bit",
         "for a while", "a while", "a bit", "there and wait"),
})
TIME = Entry("TIME", "a time unit after 'wait (for) N': adds nothing", {
    "": ("seconds", "second", "sec", "secs", "s", "minutes", "minute", "min", "mins", "moments", "moment"),
})
PASS = Entry("PASS", "pass / cross / traverse (a gate): a pass_through", {
    "pass": _verb("pass", "cross", "traverse", "thread", "negotiate", "clear", "transit through"),
}, slot="action")
TAKE = Entry("TAKE", "take / use / enter (a gate, a tunnel): a pass_through", {
    "pass": _verb("take", "use", "enter", "go into"),
}, slot="action")
READ = Entry("READ", "read: a read step (going close enough is part of it)", {
    "read": _verb("read", "read out", "read off", "read aloud", "decipher", "read back"),
}, slot="action")
TELL = Entry("TELL", "tell / report / identify (the letter): a read step", {
    "read": (*_verb("tell", "report", "identify", "say", "give", "name", "check", "find out", "note",
                    "record", "let know", "look at", "work out", "figure out", "determine", "confirm", "spell out",
                    "tell back"), "let me know", "tell me", "tell us", "give me", "report back"),
}, slot="action")
WH = Entry("WH", "a question word: the object asked about is the target", {
    "which": ("which", "which one", "which of the", "which of"), "what": ("what", "what kind of"),
    "where": ("where", "whereabouts"),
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
                     "stay apart from", "give way to", "stay off of", "keep off of"),
               "stay away", "keep away", "stay clear", "keep clear", "steer clear"),
}, slot="avoid")  # fmt: skip
KEEP = Entry("KEEP", "keep / stay + a distance + from: an Avoid with clearance_m", {
    "keep": _verb("keep", "stay", "remain", "maintain", "hold", "leave"),
}, slot="avoid")
CONTACT = Entry("CONTACT", "after not / never / without: an Avoid ('don't touch', 'without hitting')", {
    "contact": _verb("touch", "hit", "bump", "bump into", "collide", "collide with", "crash", "crash into",
                     "strike", "ram", "brush", "graze", "run into", "knock", "smash into", "bang into",
                     "come into contact with", "make contact with", "contact", "scrape", "scratch",
                     "run over", "disturb", "crash against", "bump against", "clip", "nudge"),
}, slot="avoid")  # fmt: skip
NEG = Entry("NEG", "a negation: with a contact verb or 'go near', an Avoid", {
    "not": ("not", "no", "never", "without", "do not", "does not", "must not", "should not", "shall not",
            "will not", "can not", "cannot", "do nt", "nor", "don t", "may not", "never ever",
            "under no circumstances", "at no point", "at no time", "try not to", "be careful not to",
            "make sure not to", "make sure you do not", "take care not to"),
}, slot="avoid")
GIVE = Entry("GIVE", "'give X a wide berth': an Avoid", {"give": _verb("give", "leave", "allow")}, slot="avoid")
BERTH = Entry("BERTH", "what 'give X ...' leaves around it", {
    "": ("a wide berth", "a berth", "wide berth", "a wide margin", "plenty of room", "plenty of space",
         "room", "space", "a lot of room", "a lot of space", "lots of room", "lots of space", "a clearance",
         "clearance", "a margin", "some room", "some space", "a big berth", "a large berth", "berth",
         "a safe berth", "a wide birth", "wide birth", "of room", "of space", "of clearance", "of berth"),
}, slot="avoid")
AVOID_AFTER = Entry("AVOID_AFTER", "after an object and 'is/are': an Avoid ('the middle one is off limits')", {
    "": ("off limits", "out of bounds", "to be avoided", "forbidden", "dangerous", "a no go", "no go",
         "not to be touched", "out of limits", "prohibited", "off bounds", "a hazard", "an obstacle",
         "must be avoided", "should be avoided", "to be kept clear of", "not allowed", "banned",
         "must not be touched", "should not be touched", "hazardous", "fragile"),
}, slot="avoid")  # fmt: skip
CLEAR_WORD = Entry("CLEAR", "between a distance and 'from/of': adds nothing ('2 m away from', '1 m clear of')", {
    "": ("away", "clear", "off", "back", "distant", "apart", "well away", "well clear", "of clearance",
         "clearance", "of distance", "distance", "of space", "of separation", "separation", "margin",
         "of margin", "away at all times", "or more"),
})
DISTANCE_NOUN = Entry("DISTANCE_NOUN", "'keep a distance of 2 m from'", {
    "": ("a distance of", "a clearance of", "a gap of", "a margin of", "distance of", "clearance of",
         "a separation of", "a minimum distance of", "a minimum clearance of", "a safety margin of",
         "a safe distance of"),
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
             "straight after", "right after that", "immediately after", "immediately afterwards", "now"),
}, slot="steps")  # fmt: skip
FIRST = Entry("FIRST", "this step comes first ('first ...', 'but first ...', 'before that ...')", {
    "first": ("first", "first of all", "to start", "to begin", "to start with", "to begin with", "start by",
              "begin by", "before anything else", "before that", "before this", "before doing that",
              "but first", "firstly", "initially", "at first", "first off", "start off by", "to start off",
              "start with", "begin with", "first things first"),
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
              "remember", "remember to"),
}, slot="avoid")  # fmt: skip
WAY_TO = Entry("WAY_TO", "a goal inside a constraint: 'on the way to X', 'to reach X' (a go_to)", {
    "go_to": ("on the way to", "on your way to", "en route to", "as you go to", "as you head to", "to reach",
              "in order to reach", "so as to reach", "to get to", "on the route to", "as you swim to",
              "while going to", "while heading to", "while you go to", "while swimming to", "on the way over to",
              "and reach", "to arrive at", "to go to", "as you make your way to", "when going to",
              "while moving to", "while travelling to", "while traveling to", "on its way to", "towards",
              "toward", "on the path to", "on your path to", "and get to", "to approach"),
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
         "the mission ends", "the mission is over", "job complete", "then done"),
})

# --- the rest of a noun phrase ----------------------------------------------------------------

DET = Entry("DET", "a definite determiner: one object", {
    "the": ("the", "this", "that", "these", "those", "your", "its", "teh", "th", "tha")})
INDEF = Entry("INDEF", "an indefinite article: any one object (in an avoid: every one)", {"a": ("a", "an", "some")})
QUANT = Entry("QUANT", "a quantifier: every matching object (Avoid.every)", {
    "every": ("any", "all", "every", "each", "both", "all the", "all of the", "each of the", "any of the",
              "every single", "none of the", "any one of the", "each and every", "all of", "any of",
              "each of", "every one of the", "all those", "all these", "any single"),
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
           "him", "her", "it directly", "thereto"),
})  # fmt: skip
SELF = Entry("SELF", "the vehicle itself: 'you', 'the vehicle', 'from the start'", {
    "": ("you", "yourself", "me", "us", "vehicle", "the vehicle", "robot", "the robot", "rov", "the rov", "auv",
         "the auv", "sub", "the sub", "submarine", "the submarine", "uuv", "the uuv", "the craft", "drone",
         "the drone", "we", "our vehicle", "your vehicle", "the start", "start", "the starting point",
         "where you start", "where you started", "where you are", "your start", "your starting position",
         "the start point", "our position", "your position", "the camera", "the boat", "ourselves",
         "the vehicle s", "your own"),
})  # fmt: skip
TO = Entry("TO", "a preposition of a go_to's goal", {
    "to": ("to", "towards", "toward", "for", "at", "over to", "up to", "on to", "onto", "as far as",
           "right up to", "straight to", "directly to", "all the way to", "near", "close to", "next to",
           "beside", "alongside", "by", "in front of", "right in front of", "up close to", "close by",
           "adjacent to", "near to", "nearby", "over", "up against", "into contact with", "right next to",
           "just in front of", "just next to", "close up to", "right by", "in", "till", "til", "upto",
           "across to", "down to", "back to", "right to", "directly in front of", "facing", "opposite",
           "before", "against", "beside of", "to within reach of", "within reach of",
           "over by", "unto"),
})  # fmt: skip
THROUGH = Entry("THROUGH", "a preposition of a pass_through", {
    "through": ("through", "thru", "under", "underneath", "beneath", "into", "in through", "right through",
                "straight through", "all the way through", "in between", "across", "between", "inside",
                "in and out of", "in and through", "threw", "trough", "throught", "though the"),
    "via": ("via", "by way of", "passing through", "going through", "by going through", "by passing through"),
})  # fmt: skip
AROUND = Entry("AROUND", "after a motion verb: an Avoid ('swim around X')", {"": ("around", "round", "past", "clear of", "away from")})
ADV = Entry("ADV", "manner words inside a verb phrase: add nothing", {
    "": ("over", "up", "straight", "directly", "slowly", "carefully", "quickly", "gently", "safely",
         "all the way", "on over", "along", "ahead", "forward to", "fast", "steadily", "cautiously", "again",
         "immediately", "then", "now", "head on", "smoothly", "calmly", "precisely", "exactly", "just",
         "yourself", "itself", "across", "out", "around to", "round to", "swiftly"),
})  # fmt: skip
OF = Entry("OF", "of / from (a distance from an object)", {
    "of": ("of", "from", "to", "off", "with", "between you and", "between yourself and", "between the vehicle and",
           "around", "round", "of the", "about", "away from", "clear of", "relative to", "towards", "toward"),
})  # fmt: skip
ON = Entry("ON", "on / to / at (a side phrase: 'on the left', 'to the right')", {
    "on": ("on", "to", "at", "towards", "toward", "in", "over on", "over to", "off to", "out on", "over at",
           "out to", "all the way on", "all the way to", "way over on", "way to", "over towards"),
})
FROM = Entry("FROM", "from (an ordinal's side: 'second from the left')", {"from": ("from", "counting from", "in from", "counted from", "starting from")})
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
           "is it", "are they", "s"),
})
AHEAD = Entry("AHEAD", "after an object: adds nothing ('the board in front of you')", {
    "": ("in front of you", "ahead of you", "ahead", "in front", "straight ahead", "in view",
         "you can see", "you see", "that you can see", "that you see", "in front of the vehicle",
         "ahead of the vehicle", "in the tank", "in the water", "nearby", "over there", "out there",
         "in the pool", "that is in front of you", "right in front of you", "directly ahead",
         "dead ahead", "in sight", "visible", "you will see", "you will find", "you find", "there",
         "in the scene", "in the area", "on the course", "of the course", "of them", "of the group",
         "of the row", "in the row", "in the group", "in the line", "of the line", "of all", "of those",
         "of them all", "among them", "again", "as well", "too", "once more"),
})  # fmt: skip
TARGET = Entry("TARGET", "'Target: pillar.', 'your goal is the red buoy': a go_to", {
    "go_to": ("target", "goal", "destination", "objective", "the target", "your target", "your goal",
              "the goal", "your destination", "the destination", "your objective", "the objective",
              "target is", "the task is to reach", "your job is to reach", "next target", "next goal",
              "the next target", "first target", "final target", "final destination", "waypoint"),
})  # fmt: skip
COLOURED = Entry("COLOURED", "after a colour: adds nothing ('the red coloured buoy')", {
    "": ("coloured", "colored", "in colour", "in color", "painted", "ish"),
})
INFINITIVE = Entry("INFINITIVE", "'to' before a verb, and modal verbs: add nothing", {
    "": ("to", "should", "must", "need to", "have to", "has to", "will", "shall", "would", "could", "can",
         "may", "might", "are to", "is to", "are going to", "going to", "gonna", "wanna", "want to",
         "need you to", "are supposed to", "ought to", "had better", "better", "got to", "gotta",
         "please try to", "try to", "try and"),
})  # fmt: skip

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
         "simply", "only", "actually", "basically", "really", "please do"),
})  # fmt: skip

PUNCT = Entry("PUNCT", "punctuation that ends a clause", {
    ".": (".",), ",": (",",), ";": (";",), ":": (":",), "!": ("!",), "?": ("?",)})

ENTRIES: tuple[Entry, ...] = (
    KIND, COLOUR, RANK, SIDE, ORDINAL, LETTER, MARKED, LETTER_TAIL, NUMBER, UNIT, AT_LEAST,
    GO, REACH, BRING, STOP, HOLD, POSITION, TIME, PASS, TAKE, READ, TELL, WH,
    AVOID, KEEP, CONTACT, NEG, GIVE, BERTH, AVOID_AFTER, CLEAR_WORD, DISTANCE_NOUN, WITHIN,
    SEQ, FIRST, BEFORE, AFTER, WHILE, WAY_TO, AND, BUT, CLOSE,
    DET, INDEF, QUANT, ONE, OTHER, PRON, SELF, TO, THROUGH, AROUND, ADV, OF, ON, FROM, IN_MIDDLE, REL, AUX,
    AHEAD, TARGET, COLOURED, INFINITIVE, FILLER, PUNCT,
)  # fmt: skip

# Words that are often mistyped: an unknown word one edit away from one of these (5 letters or more)
# is read as it. Short words are never corrected: "sing" is not "sign", "pipe" is not "pile".
CORRECTABLE: tuple[Entry, ...] = (KIND, COLOUR, RANK, ORDINAL, GO, REACH, READ, AVOID, CONTACT, MARKED)


def index(entries: Iterable[Entry] = ENTRIES) -> dict[tuple[str, ...], dict[str, Any]]:
    """phrase (as words) -> {category: value}. A phrase may have several categories ('first')."""
    out: dict[tuple[str, ...], dict[str, Any]] = {}
    for e in entries:
        for value, phrases in e.words.items():
            for p in phrases:
                out.setdefault(tuple(p.split()), {}).setdefault(e.category, value)
    return out


def correctable_words() -> dict[str, tuple[str, ...]]:
    """Single words a typo may be corrected to (5+ letters), mapped to their phrase."""
    out: dict[str, tuple[str, ...]] = {}
    for e in CORRECTABLE:
        for phrases in e.words.values():
            for p in phrases:
                if " " not in p and len(p) >= 5 and p.isalpha():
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
        "in none of them is unknown, and the mission is refused naming it. Phrases of several words are",
        "matched longest first. A mistyped word of five letters or more, one edit (a letter added, dropped,",
        "changed, or two swapped) from a word of the categories "
        + ", ".join(f"`{e.category}`" for e in CORRECTABLE)
        + ", is read as that word; shorter words are never corrected.",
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
