"""ACT presets by scale, and the one builder of lerobot's ``ACTConfig`` from a preset.

A scale's ACT preset and its cached-map recipe are parts of the scale's tree
(:class:`uaf_mini.scale.Scale`, fields ``act`` and ``act_on_cached_maps``); :data:`PRESETS`
and :data:`ON_CACHED_MAPS` are views of them by scale name, and :func:`get_preset` returns
the preset of a scale with optional field overrides. :func:`build_act_config` passes the
preset's ``ACTConfig`` fields to ``ACTConfig(**fields)``, so lerobot's own checks (chunk
size against action steps, ensembling with one action step) run there; the checks lerobot
lacks run in :class:`~uaf_mini.config.ActPreset` itself. The reasoning behind each value is
in the book chapter *The augmented ACT*; the paper's values are described in
:mod:`uaf_mini.learn.policy`.
"""

from __future__ import annotations

import argparse
import re
from dataclasses import Field, fields, replace
from typing import Any

from uaf_mini.config import FORMER_ACT_NAMES, ActPreset, describe_bounds, field_docs
from uaf_mini.scale import SCALES, Scale, get_scale

__all__ = [
    "FORMER_ACT_NAMES",
    "ON_CACHED_MAPS",
    "PRESETS",
    "PRESET_FLAGS",
    "ActPreset",
    "add_preset_flags",
    "flag_help",
    "build_act_config",
    "get_preset",
    "upgrade_preset_dict",
]

#: The ACT preset of every scale (a view of ``get_scale(name).act``).
PRESETS: dict[str, ActPreset] = {name: sc.act for name, sc in SCALES.items()}

#: Fields of a scale's preset that change when a policy trains on the cached maps of a frozen
#: encoder (``uaf train --encoder``, :mod:`uaf_mini.learn.encoder`); a view of
#: ``get_scale(name).act_on_cached_maps``, whose comment in :mod:`uaf_mini.scale` says how the
#: course values were chosen.
ON_CACHED_MAPS: dict[str, dict[str, Any]] = {name: dict(sc.act_on_cached_maps) for name, sc in SCALES.items()}


def build_act_config(preset: ActPreset, pretrained_backbone_weights: str | None = None, **extra: Any):
    """Build lerobot's ``ACTConfig`` from a preset: ``ACTConfig(**preset.act_fields(), ...)``.

    Args:
        preset: The preset; its ``ACTConfig`` fields (:meth:`~uaf_mini.config.ActPreset.act_fields`)
            go to lerobot under their names.
        pretrained_backbone_weights: torchvision weights the backbone starts from (``None``: a
            random start; :func:`uaf_mini.learn.policy.resolve_backbone_weights` decides it from
            the preset's ``pretrained_backbone``).
        **extra: Further ``ACTConfig`` fields (``input_features``, ``output_features``, ``device``).

    Raises:
        ValueError: When lerobot refuses the preset (one line, with lerobot's reason).
    """
    from lerobot.policies.act import ACTConfig

    kwargs = {"device": "cpu", "push_to_hub": False, **extra}
    try:
        return ACTConfig(
            **preset.act_fields(), pretrained_backbone_weights=pretrained_backbone_weights, **kwargs
        )
    except (ValueError, NotImplementedError) as err:
        reason = " ".join(str(err).split())
        raise ValueError(
            f"invalid ACT preset, lerobot's ACTConfig refuses it: {reason} Change those fields."
        ) from None


def get_preset(scale: str | Scale | None = None, cached_maps: bool = False, **overrides: Any) -> ActPreset:
    """Return the preset of a scale, with optional field overrides, checked by lerobot too.

    Args:
        scale: Scale name or :class:`~uaf_mini.scale.Scale`; ``None`` reads
            ``UAF_SCALE``.
        cached_maps: The preset for training on a frozen encoder's cached maps
            (:data:`ON_CACHED_MAPS` applied before the overrides).
        **overrides: Preset fields to replace (e.g. ``steps=200``); ``None``
            values are ignored.

    Raises:
        ValueError: For an unknown scale or preset field, or a preset that the preset's own
            checks or lerobot's ``ACTConfig`` refuse.
    """
    sc = scale if isinstance(scale, Scale) else get_scale(scale)
    overrides = {k: v for k, v in overrides.items() if v is not None}
    unknown = set(overrides) - {f.name for f in fields(ActPreset)}
    if unknown:
        known = ", ".join(f.name for f in fields(ActPreset))
        raise ValueError(f"unknown preset field(s) {sorted(unknown)}; the preset's fields are {known}")
    preset = replace(sc.act_preset(cached_maps), **overrides)
    build_act_config(preset)
    return preset


def upgrade_preset_dict(values: dict[str, Any]) -> dict[str, Any]:
    """A preset dict (``run.json``'s ``preset``) with today's field names.

    Runs written before the ``ACTConfig`` fields took lerobot's names (``lr`` for
    ``optimizer_lr``...) then read as if written now, so that they can still be resumed.
    """
    return {FORMER_ACT_NAMES.get(k, k): v for k, v in values.items()}


# ------------------------------------------------------------ uaf train flags
#: Preset fields with a ``uaf train`` flag of their own (``steps`` is ``--steps``).
PRESET_FLAGS = tuple(f.name for f in fields(ActPreset) if f.name != "steps")


def _parse_bool(text: str) -> bool:
    t = str(text).strip().lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _optional(parse):
    """An ``argparse`` type that takes ``off`` (or ``none``) for a field that may be ``None``."""

    def parse_or_off(text: str) -> float | str:
        if str(text).strip().lower() in ("none", "off"):
            return "off"
        try:
            return parse(text)
        except argparse.ArgumentTypeError as err:
            raise argparse.ArgumentTypeError(f"{err} (or 'off')") from None

    parse_or_off.__name__ = getattr(parse, "__name__", "value")
    return parse_or_off


def flag_type(f: Field):
    """The ``argparse`` type of a preset field's flag: its kind, and the range of its metadata."""
    from uaf_mini.utils.arguments import float_in, int_at_least

    kind = str(f.type)
    bounds = f.metadata.get("bounds")
    if kind == "bool":
        return _parse_bool
    if bounds is None:
        return str
    low, high, low_open, high_open = bounds
    parse = (
        int_at_least(int(low) + int(low_open))
        if kind.startswith("int")
        else float_in(low, high, low_open=low_open, high_open=high_open)
    )
    return _optional(parse) if "None" in kind else parse


def flag_help(f: Field | str, docs: dict[str, str] | None = None) -> str:
    """A flag's help: the field's description, its type and range, and each scale's value.

    Args:
        f: A field of :class:`~uaf_mini.config.ActPreset`, or its name.
        docs: The fields' descriptions (default: :func:`~uaf_mini.config.field_docs`).
    """
    if isinstance(f, str):
        f = next(x for x in fields(ActPreset) if x.name == f)
    docs = field_docs(ActPreset) if docs is None else docs
    optional = " | None" in str(f.type)
    kind = str(f.type).replace(" | None", "")
    bounds = f.metadata.get("bounds")
    if bounds is not None:
        kind += " " + describe_bounds(bounds)
    if optional:
        kind += ", or off"
    values = ", ".join(f"{name} {getattr(sc.act, f.name)}" for name, sc in SCALES.items())
    cached = ", ".join(
        f"{name} {sc.act_on_cached_maps[f.name]}"
        for name, sc in SCALES.items()
        if f.name in sc.act_on_cached_maps
    )
    text = f"{docs.get(f.name, f.name)} [{kind}; default: the scale's, {values}"
    text += f"; on cached maps {cached}]" if cached else "]"
    text = re.sub(r":\w+:`~?([^`]*)`", r"\1", text)  # Sphinx roles: their target
    return text.replace("%", "%%").replace("``", "")


def add_preset_flags(group) -> None:
    """Add one flag per preset field but ``steps`` to an ``argparse`` group (``--chunk-size N``...).

    Each flag's type, range, choices and help come from the field of
    :class:`~uaf_mini.config.ActPreset` (its metadata and its docstring) and its default from
    each scale's tree; every default is ``None`` (keep the scale's value), ``off`` switches an
    optional field off.
    """
    docs = field_docs(ActPreset)
    for f in fields(ActPreset):
        if f.name not in PRESET_FLAGS:
            continue
        kind = str(f.type)
        metavar = {"bool": "BOOL", "int": "N", "float": "X", "str": "TEXT"}.get(kind, "X|off")
        group.add_argument(
            "--" + f.name.replace("_", "-"),
            dest=f.name,
            type=flag_type(f),
            default=None,
            metavar=metavar,
            choices=f.metadata.get("choices"),
            help=flag_help(f, docs),
        )
