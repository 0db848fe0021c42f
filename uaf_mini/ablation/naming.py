"""The policy-naming grammar of the Unified Ablation Framework.

A policy name says which sensors a policy may see. The paper writes names such
as ``A``, ``WA-P`` or ``S_LWA-PV_AT_A``; this module parses them into a
:class:`SensorConfig` and prints a configuration back in one canonical form.

Grammar (``[...]`` optional, ``{...}`` one or more)::

    name     := [ "R-" ] cameras [ "-" proprio ]
    cameras  := { camera }            each letter at most once, order S W A
    camera   := ( "S" | "W" | "A" ) [ "_L" | "_R" ]
    proprio  := { item }              each letter at most once, order P V T
    item     := "P" | ( "V" | "T" ) [ "_A" | "_H" ]

* ``S`` static head stereo pair (``cam_left_high``, ``cam_right_high``),
  ``W`` both wrist cameras, ``A`` the active stereo pair on the pan-tilt neck.
  ``_L`` / ``_R`` after a camera letter keeps only the left / right camera of
  that pair.
* ``P`` fingertip pressure of both hands (12 values per hand), ``V`` joint
  velocities, ``T`` joint torques, of arms and hands; ``_A`` restricts ``V`` or
  ``T`` to the arms, ``_H`` to the hands.
* Joint positions of both arms and both hands (28 values) are always in the
  state. The pan/tilt position of the active camera (2 values) is in the state
  exactly when an active camera is used.
* The optional ``R-`` prefix (ResNet18 backbone) of the paper's experiment
  files is accepted and dropped: every policy here uses ResNet18.

Example:
    >>> cfg = parse("S_LWA-PV_AT_A")
    >>> cfg.state_dim, len(cfg.cameras)
    (82, 5)
    >>> cfg.latex()
    'S$_L$WA-PV$_A$T$_A$'
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from uaf_mini import layout

GRAMMAR = """\
policy-name grammar:
    name    := cameras [ "-" proprio ]
    cameras := one or more of S, W, A (in this order, each once),
               each optionally followed by _L or _R (keep the left/right camera only)
    proprio := one or more of P, V, T (in this order, each once);
               V and T may be followed by _A (arms only) or _H (hands only)
  S = static head stereo pair, W = both wrist cameras, A = active stereo pair,
  P = fingertip pressure, V = joint velocities, T = joint torques.
  examples: A, A-P, SW, S_LWA, W_RA, WA-PV_AT_A, S_LWA-PV_AT_A"""

#: Camera letters, in canonical order, with the pair each one names.
CAMERA_GROUPS: dict[str, tuple[str, str]] = {
    "S": layout.STATIC_CAMERAS,
    "W": layout.WRIST_CAMERAS,
    "A": layout.ACTIVE_CAMERAS,
}
_GROUP_WORDS = {"S": "static", "W": "wrist", "A": "active"}
_SIDE_OF = {"L": "left", "R": "right"}
_PROPRIO_ORDER = ("P", "V", "T")
_TOKEN = re.compile(r"([A-Za-z])(?:_([A-Za-z]?))?")

#: The eleven distinct policies of the paper's Table I, in table order.
TABLE_I_POLICIES: tuple[str, ...] = (
    "A",
    "A-P",
    "SW",
    "S_LWA",
    "WA",
    "WA-P",
    "WA-PV_AT_A",
    "W_RA",
    "S",
    "S_LWA-P",
    "S_LWA-PV_AT_A",
)

#: The 15 policy-task runs of Table I (the paper trains 8 policies on the can
#: task and 7 on the cube task).
TABLE_I_RUNS: dict[str, tuple[str, ...]] = {
    "sort_cans": ("A", "A-P", "SW", "S_LWA", "WA", "WA-P", "WA-PV_AT_A", "W_RA"),
    "cube_in_box": ("A", "S", "S_LWA-P", "S_LWA-PV_AT_A", "WA", "WA-P", "WA-PV_AT_A"),
}


def _camera_side(camera: str) -> str:
    return "left" if "_left_" in camera else "right"


@dataclass(frozen=True)
class SensorConfig:
    """Which sensor streams one policy may use.

    Build one with :func:`parse`; ``str(cfg)`` gives the canonical name back.

    Attributes:
        cameras: Names from :data:`uaf_mini.layout.CAMERAS`; stored in layout
            order whatever order they are given in.
        pressure: Fingertip pressure of both hands (12 values per hand).
        velocity_arm: Joint velocities of both arms.
        velocity_hand: Joint velocities of both hands.
        torque_arm: Joint torques of both arms.
        torque_hand: Joint torques of both hands.
    """

    cameras: tuple[str, ...]
    pressure: bool = False
    velocity_arm: bool = False
    velocity_hand: bool = False
    torque_arm: bool = False
    torque_hand: bool = False

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        unknown = [c for c in cams if c not in layout.CAMERAS]
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown}; expected names from {layout.CAMERAS}")
        if len(set(cams)) != len(cams):
            raise ValueError(f"camera listed twice in {cams}")
        if not cams:
            raise ValueError("a policy needs at least one camera\n" + GRAMMAR)
        object.__setattr__(self, "cameras", tuple(c for c in layout.CAMERAS if c in cams))

    # ------------------------------------------------------------------ names
    def _camera_tokens(self) -> list[tuple[str, str]]:
        """Return ``(letter, subscript)`` pairs in canonical order."""
        tokens = []
        for letter, pair in CAMERA_GROUPS.items():
            kept = [c for c in pair if c in self.cameras]
            if len(kept) == 2:
                tokens.append((letter, ""))
            elif len(kept) == 1:
                tokens.append((letter, "L" if _camera_side(kept[0]) == "left" else "R"))
        return tokens

    def _proprio_tokens(self) -> list[tuple[str, str]]:
        tokens = []
        if self.pressure:
            tokens.append(("P", ""))
        for letter, arm, hand in (
            ("V", self.velocity_arm, self.velocity_hand),
            ("T", self.torque_arm, self.torque_hand),
        ):
            if arm and hand:
                tokens.append((letter, ""))
            elif arm:
                tokens.append((letter, "A"))
            elif hand:
                tokens.append((letter, "H"))
        return tokens

    @property
    def name(self) -> str:
        """The canonical policy name, e.g. ``S_LWA-PV_AT_A``."""
        cams = "".join(f"{l}_{s}" if s else l for l, s in self._camera_tokens())
        prop = "".join(f"{l}_{s}" if s else l for l, s in self._proprio_tokens())
        return f"{cams}-{prop}" if prop else cams

    def __str__(self) -> str:
        return self.name

    def latex(self) -> str:
        """Return the name for plot labels, e.g. ``S$_L$WA-PV$_A$T$_A$``.

        Only the letter after an underscore becomes a subscript, as in the
        paper's plotting code.
        """

        def fmt(tokens: list[tuple[str, str]]) -> str:
            return "".join(f"{l}$_{s}$" if s else l for l, s in tokens)

        cams, prop = fmt(self._camera_tokens()), fmt(self._proprio_tokens())
        return f"{cams}-{prop}" if prop else cams

    def describe(self) -> str:
        """Return a plain-English description.

        Example: ``"static left + wrist + active cameras; pressure, arm
        velocities, arm torques"``.
        """
        words = []
        for letter, sub in self._camera_tokens():
            words.append(_GROUP_WORDS[letter] + (f" {_SIDE_OF[sub]}" if sub else ""))
        n = len(self.cameras)
        cams = " + ".join(words) + (" camera" if n == 1 else " cameras")
        extras = []
        if self.pressure:
            extras.append("pressure")
        for word, arm, hand in (
            ("velocities", self.velocity_arm, self.velocity_hand),
            ("torques", self.torque_arm, self.torque_hand),
        ):
            if arm and hand:
                extras.append(f"arm and hand {word}")
            elif arm:
                extras.append(f"arm {word}")
            elif hand:
                extras.append(f"hand {word}")
        prop = ", ".join(extras) if extras else "joint positions only"
        return f"{cams}; {prop}"

    # ----------------------------------------------------------------- streams
    @property
    def uses_active_camera(self) -> bool:
        """Whether an active camera is used (then the pan/tilt position is in the state)."""
        return any(c in layout.ACTIVE_CAMERAS for c in self.cameras)

    @property
    def image_keys(self) -> tuple[str, ...]:
        """Dataset keys of the selected cameras, in layout order."""
        return tuple(layout.image_key(c) for c in self.cameras)

    def _keeps(self, part: str, quantity: str) -> bool:
        if quantity == "qpos":
            return part != "camera" or self.uses_active_camera
        arm = part.endswith("arm")
        if quantity == "qvel":
            return self.velocity_arm if arm else self.velocity_hand
        if quantity == "torque":
            return self.torque_arm if arm else self.torque_hand
        if quantity == "pressure":
            return self.pressure
        raise KeyError(quantity)  # pragma: no cover - layout has no other quantity

    @property
    def state_parts(self) -> tuple[tuple[str, str], ...]:
        """``(part, quantity)`` pairs kept in the state, in master order."""
        return tuple(
            (part, q) for part in layout.PARTS for q in layout.PART_QUANTITIES[part] if self._keeps(part, q)
        )

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the kept state entries, a subset of :data:`layout.STATE_NAMES` in master order."""
        names = []
        for part, q in self.state_parts:
            names += layout.STATE_NAMES[layout.state_slice(part, q)]
        return tuple(names)

    @property
    def state_dim(self) -> int:
        """Size of the augmented state vector."""
        return len(self.state_names)


def _fail(name: str, why: str) -> ValueError:
    return ValueError(f"invalid policy name {name!r}: {why}\n{GRAMMAR}")


def _tokens(name: str, text: str, what: str) -> list[tuple[str, str]]:
    """Split ``text`` into ``(letter, subscript)`` pairs, checking the characters."""
    tokens, pos = [], 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise _fail(name, f"unexpected character {text[pos]!r} in the {what} part")
        letter, sub = m.group(1), m.group(2)
        if sub == "":
            raise _fail(name, f"'_' after {letter!r} must be followed by a subscript letter")
        tokens.append((letter, sub or ""))
        pos = m.end()
    return tokens


def parse(name: str) -> SensorConfig:
    """Parse a policy name into a :class:`SensorConfig`.

    Letters are case-sensitive; surrounding whitespace is ignored and the
    ``R-`` backbone prefix of the paper's experiment files is accepted.

    Args:
        name: A policy name such as ``"WA-PV_AT_A"``.

    Returns:
        The sensor configuration; ``str()`` of it is the canonical name.

    Raises:
        ValueError: If the name does not follow :data:`GRAMMAR`; the message
            says what is wrong and shows the grammar.
    """
    if not isinstance(name, str):
        raise TypeError(f"policy name must be a str, got {type(name).__name__}")
    text = name.strip()
    if not text:
        raise _fail(name, "the name is empty")
    if text.startswith("R-"):
        text = text[2:]
    if text.count("-") > 1:
        raise _fail(name, "more than one '-'; cameras come before the single '-', sensors after it")
    cam_text, _, prop_text = text.partition("-")
    if not cam_text:
        raise _fail(name, "no camera before '-'; a policy needs at least one camera (S, W or A)")
    if "-" in text and not prop_text:
        raise _fail(name, "nothing after '-'; drop the '-' or add P, V or T")

    cameras: list[str] = []
    seen: list[str] = []
    for letter, sub in _tokens(name, cam_text, "camera"):
        if letter not in CAMERA_GROUPS:
            hint = " (proprioception goes after '-')" if letter in _PROPRIO_ORDER else ""
            raise _fail(name, f"{letter!r} is not a camera letter; use S, W or A{hint}")
        if letter in seen:
            raise _fail(
                name, f"camera {letter!r} appears twice (write it once; {letter} alone means both cameras)"
            )
        if seen and list(CAMERA_GROUPS).index(letter) < list(CAMERA_GROUPS).index(seen[-1]):
            raise _fail(name, f"cameras must be written in the order S, W, A ({letter!r} after {seen[-1]!r})")
        seen.append(letter)
        pair = CAMERA_GROUPS[letter]
        if sub == "":
            cameras += pair
        elif sub in _SIDE_OF:
            cameras += [c for c in pair if _camera_side(c) == _SIDE_OF[sub]]
        else:
            raise _fail(name, f"camera subscript '_{sub}' after {letter!r} is invalid; use _L or _R")

    flags = dict(pressure=False, velocity_arm=False, velocity_hand=False, torque_arm=False, torque_hand=False)
    seen = []
    for letter, sub in _tokens(name, prop_text, "sensor"):
        if letter not in _PROPRIO_ORDER:
            hint = " (cameras go before '-')" if letter in CAMERA_GROUPS else ""
            raise _fail(name, f"{letter!r} is not a sensor letter; use P, V or T{hint}")
        if letter in seen:
            raise _fail(name, f"sensor {letter!r} appears twice")
        if seen and _PROPRIO_ORDER.index(letter) < _PROPRIO_ORDER.index(seen[-1]):
            raise _fail(name, f"sensors must be written in the order P, V, T ({letter!r} after {seen[-1]!r})")
        seen.append(letter)
        if letter == "P":
            if sub:
                raise _fail(name, f"'P' takes no subscript (got '_{sub}'); pressure is always both hands")
            flags["pressure"] = True
            continue
        if sub not in ("", "A", "H"):
            raise _fail(name, f"subscript '_{sub}' after {letter!r} is invalid; use _A (arms) or _H (hands)")
        key = "velocity" if letter == "V" else "torque"
        flags[f"{key}_arm"] = sub in ("", "A")
        flags[f"{key}_hand"] = sub in ("", "H")
    return SensorConfig(cameras=tuple(cameras), **flags)


def canonical(name: str) -> str:
    """Return the canonical spelling of a policy name (e.g. drops ``R-``)."""
    return str(parse(name))
