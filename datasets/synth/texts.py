"""Words for the generated scenes: CORE4D action labels and InterHuman sentences.

CORE4D: one action label per sequence, ``<class>_<scene>_<object>_<what varies>`` with the
class one of CORE4D's real action classes (``move1`` moving together, ``move2`` moving
together to a place both know, ``raise``, ``rot`` turning it round, ``pass1`` person 1 hands
it to person 2, ``pass2`` the other way, ``join`` / ``leave`` person 2 joins or leaves midway),
e.g. ``pass1_handover_box_right_hand``.

InterHuman: three sentences per sequence, drawn without repetition from the scene's
templates and filled with what was drawn (which hand, how fast, which way, who starts), so
texts differ where the motion differs. ``left``/``right`` and ``clockwise``/
``counterclockwise`` are the words InterGen swaps when it mirrors a sequence.
"""

from __future__ import annotations

import numpy as np

from sketch2colab.datasets.synth.choreo import speed_word

HANDS = ("left", "right")
WHO = ("the first person", "the second person")
OTHER = ("the second person", "the first person")

_OBJECT_CLASS = {"carry": "move1", "carry_to": "move2", "around": "move1", "lift": "raise",
                 "raise_rot": "raise", "rot": "rot", "push": "move1", "drag": "move2",
                 "onto_surface": "move2", "take_down": "move2", "handoff": "pass1",
                 "pass_back": "pass2", "one_hand": "pass1", "place": "move2", "join": "join",
                 "leave": "leave"}


def _turn(angle: float, limit: float = 0.25) -> str:
    return "straight" if abs(angle) < limit else ("turn_left" if angle > 0 else "turn_right")


def _pace(speed: float, slow: float, fast: float) -> str:
    return "slow" if speed < slow else ("fast" if speed > fast else "steady")


def object_label(scene: str, params: dict, category: str) -> str:
    """The CORE4D action label ``<class>_<scene>_<object>_<what varies>`` (module docstring)."""
    p = params
    detail = {
        "carry": lambda: f"{_pace(p['speed'], 0.5, 0.65)}_{_turn(p['turn'])}",
        "carry_to": lambda: f"{_pace(p['speed'], 0.5, 0.65)}_{_turn(p['turn'])}",
        "around": lambda: f"detour_{p['side']}_{_pace(p['speed'], 0.55, 0.65)}",
        "lift": lambda: "chest_high" if p["height"] < 0.75 else "head_high",
        "raise_rot": lambda: "clockwise" if p["turn"] < 0 else "counterclockwise",
        "rot": lambda: "clockwise" if p["turn"] < 0 else "counterclockwise",
        "push": lambda: f"{_pace(p['speed'], 0.45, 0.52)}_{'far' if p['distance'] > 1.6 else 'near'}",
        "drag": lambda: f"{_pace(p['speed'], 0.42, 0.48)}_{'far' if p['distance'] > 1.5 else 'near'}",
        "onto_surface": lambda: "low" if p["height"] < 0.62 else "high",
        "take_down": lambda: "low" if p["height"] < 0.62 else "high",
        "handoff": lambda: f"{HANDS[p['take_hand']]}_hand_{_turn(p['turn'], 0.2)}",
        "pass_back": lambda: f"{HANDS[p['take_hand']]}_hand_{_turn(p['turn'], 0.2)}",
        "one_hand": lambda: f"{HANDS[p['give_hand']]}_to_{HANDS[p['take_hand']]}",
        "place": lambda: "near" if p["distance"] < 1.0 else "far",
        "join": lambda: f"{'long' if p['drag'] > 1.0 else 'short'}_drag_{_turn(p['turn'], 0.3)}",
        "leave": lambda: f"{'long' if p['drag'] > 0.8 else 'short'}_drag_away_{p['away']}",
    }[scene]()
    return f"{_OBJECT_CLASS[scene]}_{scene}_{category}_{detail}"


def object_sentences(scene: str, params: dict, category: str, rng: np.random.Generator
                     ) -> tuple[str, str, str]:
    """Three plain sentences for an object scene (kept in memory; CORE4D has no captions)."""
    label = object_label(scene, params, category).split("_")
    words = " ".join(label[1:])
    return (f"two people {words}", f"{label[0]}: {words}", f"the pair and the {category}: {words}")


def _person_fields(scene: str, p: dict) -> dict:
    """Words for the slots of a person scene's templates."""
    f = {"speed": speed_word(p.get("speed", 1.1))}
    if "hand" in p:
        f["hand"] = HANDS[p["hand"]]
    for key in ("wave_hand", "answer_hand", "give_hand", "take_hand"):
        if key in p:
            f[key] = HANDS[p[key]]
    for key in ("talker", "first", "greeter"):
        if key in p:
            f[key], f[key + "_other"] = WHO[p[key]], OTHER[p[key]]
    for key in ("turn", "direction", "side"):
        if key in p:
            f[key] = p[key]
    if "clockwise" in p:
        f["rotation"] = "clockwise" if p["clockwise"] else "counterclockwise"
    if "shoulder" in p:
        f["shoulder"] = HANDS[p["shoulder"]]
    return f


def _extra_fields(scene: str, p: dict) -> dict:
    """Scene-specific phrases (what was drawn, in words)."""
    if scene == "pass_by":  # keeping to the left, they pass right shoulder to right shoulder
        return {"greeting": p["greeting"], "keep": p["keep"],
                "shoulder": "right" if p["keep"] == "left" else "left"}
    if scene == "high_five":
        return {"five": "a double high five" if p["double"] else "a high five",
                "hands_phrase": "both hands" if p["double"] else f"the {HANDS[p['hand']]} hand",
                "after_phrase": "walk on past each other" if p["after"] == "walk on" else "step back"}
    if scene == "hug":
        return {"hold_word": "long" if p["hold"] > 2.2 else "short",
                "arms_phrase": ("one's arms over the other's shoulders" if p["high"]
                                else "their arms around each other's backs")}
    if scene == "bow":
        return {"timing": "at the same time" if p["together"] else "one after the other",
                "depth_word": "deeply" if p["depth"] > 0.7 else "slightly"}
    if scene == "push":
        return {"distance_word": "several steps" if p["distance"] > 0.95 else "a step or two",
                "reaction": ", then points back at the pusher" if p["angry"] else ""}
    if scene == "point_follow":
        return {"direction_phrase": "behind them" if p["direction"] == "behind"
                else f"to the {p['direction']}"}
    if scene == "talk":
        return {"hands_phrase": "both hands" if p["both_hands"] else "one hand"}
    if scene == "circle":
        return {"amount": "more than halfway round" if p["sweep"] > np.pi else "halfway round",
                "guard_phrase": "hands raised" if p["guard"] else "arms loose"}
    if scene == "dance_turn":
        return {"bow_phrase": " and they bow" if p["bow"] else ""}
    if scene == "spar":
        return {"distance_word": "close" if p["gap"] < 1.3 else "at arm's length"}
    if scene == "dance":
        return {"tempo": "fast" if p["beat"] < 0.53 else "slow",
                "turn_phrase": ", each turning once" if p["turns"] else "",
                "size": "wide" if p["width"] > 0.33 else "small"}
    if scene == "exercise":
        return {"kind": p["kind"], "timing": "in step" if p["in_step"] else "taking turns"}
    return {}


_PERSON_TEMPLATES: dict[str, tuple[str, ...]] = {
    "approach": (
        "two people walk {speed} towards each other and stop face to face",
        "two persons approach each other {speed}, then {talker} starts talking",
        "the pair comes together from opposite sides and {talker} talks while {talker_other} listens",
        "two people meet in the middle and {talker} begins to chat",
        "walking {speed}, two people close the distance between them and stop to talk"),
    "handshake": (
        "two people walk up to each other and shake {hand} hands",
        "two persons meet, shake hands with their {hand} hands and step back",
        "the pair approaches {speed}, greets with a {hand}-handed handshake and parts",
        "two people shake hands using the {hand} hand, then move apart",
        "after walking towards each other {speed}, two people shake hands"),
    "pass_by": (
        "two people walk past each other, each keeping to the {keep}",
        "two persons pass by each other {speed}; {greeter} {greeting} on the way",
        "walking in opposite directions, the two cross paths and {greeter} {greeting} at {greeter_other}",
        "two people walk {speed} in opposite directions and pass {shoulder} shoulder to {shoulder} shoulder",
        "{greeter} {greeting} while passing {greeter_other}"),
    "wave_answer": (
        "one person waves with the {wave_hand} hand and the other waves back with the {answer_hand} hand",
        "a person waves from across the room; the other turns {turn}, waves back and walks over {speed}",
        "two people wave at each other, then the second one walks {speed} to the first",
        "the first person waves the {wave_hand} hand; the second answers with the {answer_hand} hand and comes closer",
        "someone waves to get attention, the other person turns {turn}, waves and approaches"),
    "high_five": (
        "two people walk up to each other and give {five} with {hands_phrase}",
        "two persons slap hands high above their heads, then {after_phrase}",
        "the pair meets {speed} and high-fives with {hands_phrase}",
        "two people greet each other with {five} and then {after_phrase}",
        "walking {speed}, two people high five using {hands_phrase}"),
    "hug": (
        "two people walk towards each other and hug",
        "two persons embrace for a {hold_word} moment and then step apart",
        "the pair meets {speed} and hugs with {arms_phrase}",
        "two friends hug, {arms_phrase}, then take a step back",
        "two people walk {speed} into a {hold_word} hug"),
    "bow": (
        "two people face each other and bow {depth_word}",
        "two persons bow to each other {timing}",
        "{first} bows and {first_other} bows too, {timing}",
        "two people step closer and greet each other with a bow, {timing}",
        "the pair bows {depth_word} to each other and then stands straight"),
    "push": (
        "one person walks up and pushes the other in the chest with both hands",
        "a person shoves the other, who stumbles back {distance_word}{reaction}",
        "the first person pushes the second person, who staggers backwards {distance_word}",
        "someone walks up {speed} and pushes the other away{reaction}",
        "one person pushes another hard and the pushed one stumbles back"),
    "point_follow": (
        "one person points {direction_phrase} with the {hand} hand and walks there; the other follows",
        "a person points {direction_phrase} and leads the other there {speed}",
        "the first person shows the way with the {hand} hand, then both walk off {speed}",
        "one points somewhere {direction_phrase}, the other looks and follows",
        "a person raises the {hand} arm to point, then walks that way with the other behind"),
    "talk": (
        "two people stand and talk, gesturing with {hands_phrase}",
        "{first} speaks first while {first_other} listens and nods",
        "two persons have a conversation, taking turns, with {hands_phrase} moving",
        "the pair chats face to face, {first} starting",
        "standing together, two people discuss something and nod at each other"),
    "circle": (
        "two people face each other and circle {rotation}",
        "two persons side-step around each other {rotation}, {guard_phrase}",
        "the pair circles {amount} {rotation}, keeping eye contact",
        "facing each other, two people move sideways in a {rotation} circle, {guard_phrase}",
        "two people step {rotation} around a shared centre, {amount}"),
    "dance_turn": (
        "holding hands up high, one person spins the other round to the {direction}{bow_phrase}",
        "a person raises the {hand} hand and the partner turns under it to the {direction}",
        "two people dance: one twirls the other{bow_phrase}",
        "the pair holds hands and the second person turns a full circle to the {direction}",
        "two people walk together, join hands and do a dance turn{bow_phrase}"),
    "pull_hand": (
        "one person takes the other by the hand with the {hand} hand and pulls them along",
        "a person grabs the other's hand, turns {turn} and walks off, pulling the other behind",
        "the first person leads the second by the hand {speed}",
        "holding the other's hand, one person walks {speed} away and the other follows",
        "someone tugs the other person along by the {hand} hand"),
    "sit_side": (
        "two people walk over and sit down side by side",
        "two persons sit next to each other and {talker} starts talking",
        "the pair walks {speed} to a bench, turns and sits down",
        "two people sit down together and {talker} chats with hand gestures",
        "after walking over {speed}, two people sit side by side"),
    "shoulder_tap": (
        "one person walks up from behind and taps the other on the {shoulder} shoulder",
        "a person taps the other's shoulder with the {hand} hand and the other turns around",
        "someone comes up behind another person {speed} and taps them; they turn and talk",
        "the first person gets the second person's attention with a tap on the {shoulder} shoulder",
        "a tap with the {hand} hand makes the person turn round to face the other"),
    "give_take": (
        "one person hands something to the other with the {give_hand} hand",
        "a person gives a small object and the other takes it with the {take_hand} hand and looks at it",
        "two people walk {speed} up to each other and one passes the other something",
        "the first person holds out the {give_hand} hand and the second takes what is in it",
        "two persons meet; one gives, the other receives with the {take_hand} hand"),
    "spar": (
        "two people spar, throwing punches and dodging",
        "two persons practise boxing {distance_word}, guards up, moving around each other",
        "the pair shadow-boxes face to face with light footwork",
        "two people circle each other with fists raised and throw jabs",
        "a boxing drill: both keep their guard up, punch and lean away from punches"),
    "dance": (
        "two people dance facing each other, stepping side to side{turn_phrase}",
        "two persons do a {tempo} step-touch dance with {size} steps{turn_phrase}",
        "the pair dances to a {tempo} beat, swinging their arms",
        "facing each other, two people sway and step from side to side",
        "two people dance together with {size} side steps{turn_phrase}"),
    "exercise": (
        "two people do {kind} side by side, {timing}",
        "two persons exercise together doing {kind}",
        "the pair works out: {kind}, {timing}",
        "side by side, two people repeat {kind}",
        "two people train together, doing {kind} {timing}"),
    "follow": (
        "one person walks ahead and the other follows, curving to the {turn}",
        "a person follows another {speed} along a path that bends to the {turn}",
        "the second person walks behind the first, both turning {turn}",
        "two people walk one behind the other, turning {turn}",
        "someone leads the way {speed} and the other keeps a step behind"),
}


def person_sentences(scene: str, params: dict, rng: np.random.Generator) -> tuple[str, str, str]:
    """The three annotation lines of an InterHuman scene (module docstring)."""
    fields = {**_person_fields(scene, params), **_extra_fields(scene, params)}
    templates = _PERSON_TEMPLATES[scene]
    picks = rng.choice(len(templates), size=3, replace=False)
    return tuple(templates[int(k)].format(**fields) for k in picks)
