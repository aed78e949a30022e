"""Command-line flags derived from the reconstruction's config dataclasses.

Every leaf of :class:`recon.config.FitConfig` with help text becomes one flag,
grouped by the part it belongs to: ``--hairstyle-steps`` sets
``steps.hairstyle_steps``, ``--method`` (the field's ``flag``) sets
``densify.upsample``; a boolean that defaults on is turned off by
``--no-NAME``. A flag left out keeps the preset's value, so the help text
shows each preset's default and nothing is restated here.
"""

from __future__ import annotations

import argparse
import dataclasses

from recon.config import PRESETS, FitConfig, leaf_fields, preset_config

__all__ = ["add_config_flags", "config_from_args", "flag_name"]

_TYPES = {"int": int, "float": float, "str": str}


def flag_name(field: dataclasses.Field) -> str:
    """The flag of a config leaf, e.g. ``--hairstyle-steps``, ``--no-report``."""
    name = field.metadata.get("flag", field.name).replace("_", "-")
    if field.type == "bool" and _default(field):
        return f"--no-{name}"
    return f"--{name}"


def _default(field: dataclasses.Field):
    if field.default is not dataclasses.MISSING:
        return field.default
    return field.default_factory()


def _defaults_text(field: dataclasses.Field) -> str:
    """``default 64; quality 256`` (the presets that change the value)."""

    def show(v):
        return " ".join(map(str, v)) if isinstance(v, tuple) else str(v)

    text = f"default {show(_default(field))}"
    for preset, values in PRESETS.items():
        if field.name in values:
            text += f"; {preset} {show(values[field.name])}"
    return text


def _argument(group, field: dataclasses.Field) -> None:
    meta, kind = field.metadata, str(field.type).replace(" | None", "")
    kw = {"dest": field.name, "default": argparse.SUPPRESS}
    if kind == "bool":
        on = _default(field)
        kw.update(action="store_false" if on else "store_true")
        help_text = f"without {meta['help']} (on by default)" if on else meta["help"]
    else:
        if kind.startswith("tuple["):
            kw.update(nargs=len(_default(field)), type=_TYPES[kind[6:-1].split(",")[0]])
        else:
            kw["type"] = _TYPES[kind]
        if "choices" in meta:
            kw["choices"] = list(meta["choices"])
        kw["metavar"] = meta.get("metavar", "X" if kw.get("type") is float else None)
        help_text = meta["help"]
        if _default(field) is not None:
            help_text += f" ({_defaults_text(field)})"
    group.add_argument(flag_name(field), help=help_text, **kw)


def add_config_flags(parser: argparse.ArgumentParser) -> None:
    """Add ``--preset`` and one flag per :class:`FitConfig` leaf, in one
    argument group per config part (titled by its path, described by the
    first paragraph of its docstring)."""
    parser.add_argument("--preset", default="fast", choices=list(PRESETS),
                        help="step counts and sampling density (default fast)")  # fmt: skip
    groups = {}
    for leaf in leaf_fields():
        if "help" not in leaf.field.metadata:
            continue
        part = leaf.path[:-1]
        if part not in groups:
            doc = " ".join((leaf.owner.__doc__ or "").strip().split("\n\n")[0].split())
            groups[part] = parser.add_argument_group(f"{'.'.join(part)} settings", doc)
        _argument(groups[part], leaf.field)


def config_from_args(args: argparse.Namespace) -> FitConfig:
    """The validated :class:`FitConfig` of ``args.preset`` with the flags given."""
    names = [x.field.name for x in leaf_fields() if "help" in x.field.metadata]
    values = {n: getattr(args, n) for n in names if hasattr(args, n)}
    if "dense_resolution" in values:
        values["dense_resolution"] = tuple(values["dense_resolution"])
    return preset_config(args.preset, **values)
