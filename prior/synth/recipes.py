"""Procedural hairstyle recipes: one per base category.

A :class:`Recipe` has continuous parameters with ranges; ``recipe.style(p)``
turns a parameter dict into an engine :class:`~prior.synth.engine.Style`.
Sampling the parameters uniformly in their ranges with a seed gives the
fine-grained variations of the category (like the paper's Houdini recipes).

Head-frame landmarks used below (metres, see :mod:`prior.head`): the top of
the head is near (0, 0.13, 0), the crown (where whorls sit) near
(0, 0.11, -0.065), the ear canals at (+-0.074, 0, -0.01), the brows near
y = 0.04, the chin near y = -0.10 and the shoulders near y = -0.2.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from prior.synth.engine import Attractor, Roots, Style
from prior.synth.noise import smooth_noise

CROWN = np.array([0.0, 0.11, -0.065])
TOP = np.array([0.0, 0.13, 0.0])


@dataclass(frozen=True)
class Recipe:
    """A hairstyle category: parameter ranges and a style builder."""

    name: str
    description: str
    params: dict[str, tuple[float, float]]
    build: Callable[[dict[str, float], int], Style]

    def sample(self, seed: int) -> dict[str, float]:
        """Parameters drawn uniformly in their ranges from ``seed``."""
        rng = np.random.default_rng([seed, 101])
        return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in self.params.items()}

    def style(self, params: dict[str, float], seed: int) -> Style:
        return self.build(params, seed)


# --- building blocks: lengths, comb directions, bald regions, cuts -----------


def _vec(v) -> np.ndarray:
    return np.asarray(v, dtype=np.float64)


def jittered(length: float, amount: float, seed: int, wavelength: float = 0.05):
    """Length varying smoothly over the scalp by +-``amount`` (relative)."""

    def fn(r: Roots) -> np.ndarray:
        return length * (1.0 + amount * np.tanh(smooth_noise(r.positions, seed, 1, wavelength)))

    return fn


def layered(top: float, bottom: float, amount: float, seed: int):
    """Length from ``top`` (highest roots) to ``bottom`` (nape), jittered."""

    def fn(r: Roots) -> np.ndarray:
        h = np.clip((r.positions[:, 1] + 0.06) / 0.19, 0.0, 1.0)
        base = bottom + (top - bottom) * h
        return base * (1.0 + amount * np.tanh(smooth_noise(r.positions, seed, 2, 0.04)))

    return fn


def front_region(r: Roots, depth: float = 0.06) -> np.ndarray:
    """Roots of the fringe: the front of the scalp, within ``depth`` of the hairline."""
    p = r.positions
    return (p[:, 2] > 0.08 - depth) & (np.abs(p[:, 0]) < 0.06)


def with_fringe(base, fringe_length: float, depth: float):
    def fn(r: Roots) -> np.ndarray:
        out = np.array(base(r), dtype=np.float64)
        front = front_region(r, depth)
        out[front] = np.minimum(out[front], fringe_length)
        return out

    return fn


def fall(back: float = 0.3):
    """Hair combed down (and a little back)."""
    return lambda r: np.broadcast_to(_vec([0.0, -1.0, -back]), r.positions.shape)


def parted(x_part: float, down: float = 0.6, back: float = 0.2, front_forward: float = 0.0):
    """Combed away from a parting line at ``x = x_part`` running front to back."""

    def fn(r: Roots) -> np.ndarray:
        p = r.positions
        side = np.tanh((p[:, 0] - x_part) / 0.01)
        v = np.stack([side, -down * np.ones(len(p)), -back * np.ones(len(p))], -1)
        if front_forward:
            front = front_region(r)
            v[front, 2] += front_forward
        return v

    return fn


def combed_back(up: float = 0.0):
    """Combed towards the back (and down the back of the head)."""
    return lambda r: np.broadcast_to(_vec([0.0, up - 0.4, -1.0]), r.positions.shape)


def forward(down: float = 0.3):
    return lambda r: np.broadcast_to(_vec([0.0, -down, 1.0]), r.positions.shape)


def whorl(base, strength: float, spin: float, radius: float = 0.05):
    """Blend a swirl around the crown into ``base`` within ``radius`` of it."""

    def fn(r: Roots) -> np.ndarray:
        v = np.array(base(r), dtype=np.float64)
        v /= np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
        off = r.positions - CROWN
        d = np.linalg.norm(off, axis=-1, keepdims=True)
        swirl = off / np.maximum(d, 1e-9) + spin * np.cross(r.normals, off) / np.maximum(d, 1e-9)
        w = strength * np.exp(-((d / radius) ** 2))
        return (1 - w) * v + w * swirl

    return fn


def radial(up: float = 0.0):
    """Straight out of the scalp (afro, buzz)."""
    return lambda r: r.normals + _vec([0.0, up, 0.0])


def mixed(a, b, weight: Callable[[Roots], np.ndarray]):
    """``a`` where ``weight`` is 0, ``b`` where it is 1."""

    def fn(r: Roots) -> np.ndarray:
        w = weight(r)[:, None]
        va, vb = np.array(a(r), dtype=np.float64), np.array(b(r), dtype=np.float64)
        va /= np.maximum(np.linalg.norm(va, axis=-1, keepdims=True), 1e-9)
        vb /= np.maximum(np.linalg.norm(vb, axis=-1, keepdims=True), 1e-9)
        return (1 - w) * va + w * vb

    return fn


def cut_below(y: float, slope_z: float = 0.0, front_y: float | None = None):
    """Tips end where ``y < y0 + slope_z * z`` (``front_y``: a fringe cut for points in front)."""

    def fn(lines: np.ndarray) -> np.ndarray:
        past = lines[..., 1] < y + slope_z * lines[..., 2]
        if front_y is not None:
            past |= (lines[..., 2] > 0.075) & (lines[..., 1] < front_y)
        return past

    return fn


def bald_receding(depth: float, temples: float, seed: int):
    """Bald where the front hairline has receded by ``depth`` (more at the temples)."""

    def fn(r: Roots) -> np.ndarray:
        p = r.positions
        line = 0.088 + depth + temples * np.exp(-(((np.abs(p[:, 0]) - 0.045) / 0.022) ** 2))
        line = line + 0.004 * smooth_noise(p, seed, 5, 0.03)
        return (p[:, 2] > -0.02) & (p[:, 1] < line) & (p[:, 2] > 0.0)

    return fn


def bald_crown(radius: float, seed: int):
    def fn(r: Roots) -> np.ndarray:
        d = np.linalg.norm(r.positions - CROWN, axis=-1)
        return d < radius * (1.0 + 0.12 * smooth_noise(r.positions, seed, 6, 0.03))

    return fn


def bald_sides(height: float, half_width: float):
    """Shaved below ``height`` except a top strip of ``half_width`` (undercut)."""

    def fn(r: Roots) -> np.ndarray:
        p = r.positions
        return (p[:, 1] < height) & ((np.abs(p[:, 0]) > half_width) | (p[:, 2] < -0.04))

    return fn


def bald_outside_strip(half_width: float):
    return lambda r: np.abs(r.positions[:, 0]) > half_width


def union(*fns):
    return lambda r: np.logical_or.reduce([f(r) for f in fns])


# --- the recipes --------------------------------------------------------------


def _buzz(p, seed):
    return Style(
        length=jittered(p["length"], 0.15, seed),
        comb=mixed(radial(), fall(p["back"]), lambda r: np.full(len(r), p["flat"])),
        lift=0.5, comb_strength=60, comb_length=0.02, gravity=0.0, clearance=0.0005,
        volume=0.0, jitter=p["jitter"],
    )  # fmt: skip


def _crew(p, seed):
    return Style(
        length=layered(p["top"], p["sides"], 0.1, seed),
        comb=whorl(mixed(forward(0.2), combed_back(), lambda r: np.full(len(r), p["back"])), 0.6, 0.5),
        lift=p["lift"], comb_strength=50, comb_length=0.03, gravity=4.0, clearance=0.001,
        volume=0.004, jitter=0.25, frizz=0.001,
    )  # fmt: skip


def _pixie(p, seed):
    base = layered(p["top"], p["sides"], 0.15, seed)
    return Style(
        length=base,
        comb=whorl(parted(p["part"], down=0.5, back=0.1, front_forward=1.0), 0.5, 0.6),
        lift=0.25, comb_strength=40, comb_length=0.05, gravity=8.0, clearance=0.002,
        volume=p["volume"], jitter=0.3, frizz=p["texture"],
    )  # fmt: skip


def _bob(p, seed):
    return Style(
        length=jittered(0.42, 0.05, seed),
        comb=parted(p["part"], down=0.7, back=0.15),
        cut=cut_below(p["cut_height"], p["a_line"], front_y=p["cut_height"] + 0.14),
        lift=0.2, gravity=14.0, clearance=0.003, volume=p["volume"],
        wave_amplitude=p["wave"], wave_period=0.07, jitter=0.1,
    )  # fmt: skip


def _lob(p, seed):
    return Style(
        length=jittered(0.5, 0.05, seed),
        comb=parted(p["part"], down=0.7, back=0.2),
        cut=cut_below(p["cut_height"], p["a_line"]),
        lift=0.2, gravity=14.0, clearance=0.003, volume=p["volume"],
        wave_amplitude=p["wave"], wave_period=p["wave_period"], jitter=0.12,
    )  # fmt: skip


def _shoulder_straight(p, seed):
    return Style(
        length=jittered(p["length"], p["jitter"], seed),
        comb=whorl(parted(p["part"], down=0.8, back=0.25), 0.3, 0.3),
        lift=0.2, gravity=16.0, clearance=0.003, volume=p["volume"], jitter=0.08,
        frizz=0.001,
    )  # fmt: skip


def _long_straight(p, seed):
    return Style(
        length=jittered(p["length"], p["jitter"], seed),
        comb=parted(p["part"], down=0.8, back=0.3),
        lift=0.15, gravity=16.0, clearance=0.003, volume=p["volume"], jitter=0.08,
        frizz=0.0015,
    )  # fmt: skip


def _long_wavy(p, seed):
    return Style(
        length=jittered(p["length"], 0.1, seed),
        comb=parted(p["part"], down=0.8, back=0.3),
        lift=0.15, gravity=18.0, clearance=0.004, volume=0.014,
        wave_amplitude=p["wave"], wave_period=p["wave_period"], clump_size=0.06,
        clump_strength=p["clumping"], jitter=0.1, frizz=0.001, variation=0.08,
    )  # fmt: skip


def _shoulder_wavy(p, seed):
    # loose spiral waves, a few turns per strand (like the real harolongo groom)
    return Style(
        length=jittered(p["length"], 0.05, seed),
        comb=parted(p["part"], down=0.8, back=0.25),
        lift=0.2, gravity=14.0, clearance=0.004, volume=p["volume"],
        curl_radius=p["curl_radius"], curl_pitch=p["curl_pitch"], curl_start=0.03,
        curl_growth=0.2, pitch_growth=0.2, clump_size=0.05, clump_strength=0.4,
        jitter=0.1, frizz=0.001, variation=0.1,
    )  # fmt: skip


def _long_curly(p, seed):
    return Style(
        length=jittered(p["length"], 0.12, seed),
        comb=parted(0.0, down=0.8, back=0.3),
        lift=0.35, gravity=10.0, clearance=0.006, volume=p["volume"],
        curl_radius=p["curl_radius"], curl_pitch=p["curl_pitch"], curl_start=0.04,
        curl_growth=0.3, pitch_growth=0.3, clump_size=0.05, clump_strength=0.6,
        jitter=0.15, frizz=0.002,
    )  # fmt: skip


def _afro(p, seed):
    centre = np.array([0.0, 0.035, -0.015])

    def length(r: Roots) -> np.ndarray:
        d = np.linalg.norm(r.positions - centre, axis=-1)
        return np.maximum(p["radius"] - d, 0.03) * (
            1 + 0.1 * smooth_noise(r.positions, seed, 3, 0.04)
        )

    return Style(
        length=length, comb=radial(0.2), lift=0.9, comb_strength=10, gravity=p["droop"],
        radial_centre=tuple(centre), radial_strength=15.0, clearance=0.004, volume=0.0,
        curl_radius=p["curl_radius"], curl_pitch=p["curl_pitch"], curl_start=0.01,
        curl_growth=0.2, clump_size=0.04, clump_strength=0.3, jitter=0.3, frizz=p["frizz"],
        variation=0.25,
    )  # fmt: skip


def _side_part(p, seed):
    return Style(
        length=layered(p["top"], p["sides"], 0.1, seed),
        comb=parted(p["part"], down=0.4, back=0.15),
        lift=0.15, comb_length=0.1, gravity=22.0, clearance=0.003, volume=p["volume"],
        jitter=0.1, wave_amplitude=0.003, wave_period=0.09,
    )  # fmt: skip


def _centre_part(p, seed):
    return Style(
        length=jittered(p["length"], 0.08, seed),
        comb=parted(0.0, down=p["down"], back=0.2),
        lift=0.15, gravity=15.0, clearance=0.003, volume=p["volume"], jitter=0.06,
        wave_amplitude=p["wave"], wave_period=0.08,
    )  # fmt: skip


def _slicked_back(p, seed):
    return Style(
        length=layered(p["top"], p["sides"], 0.1, seed),
        comb=combed_back(p["up"]),
        lift=0.05, comb_strength=60, comb_length=p["hold"], gravity=6.0, clearance=0.002,
        volume=0.006, jitter=0.04,
    )  # fmt: skip


def _quiff(p, seed):
    def length(r: Roots) -> np.ndarray:
        base = layered(p["top"], p["sides"], 0.1, seed)(r)
        front = np.clip((r.positions[:, 2] + 0.02) / 0.09, 0, 1) * (
            np.abs(r.positions[:, 0]) < 0.05
        )
        return base * (1 + 0.6 * front)

    def comb(r: Roots) -> np.ndarray:
        front = np.clip((r.positions[:, 2] + 0.02) / 0.09, 0, 1)[:, None]
        up = np.array([0.0, 0.8, -0.6])
        back = np.array([0.0, 0.1, -1.0])
        sides = np.stack([np.sign(r.positions[:, 0]), -np.ones(len(r)), -np.ones(len(r))], -1)
        top = np.abs(r.positions[:, 0])[:, None] < 0.045
        return np.where(top, front * up * p["height"] + (1 - front) * back, sides)

    return Style(
        length=length, comb=comb, lift=0.4, comb_strength=50, comb_length=0.04,
        gravity=p["droop"], clearance=0.002, volume=0.008, jitter=0.1,
    )  # fmt: skip


def _fringe(p, seed):
    base = jittered(p["length"], 0.06, seed)

    def comb(r: Roots) -> np.ndarray:
        v = np.array(fall(0.3)(r), dtype=np.float64)
        v[front_region(r, p["depth"])] = forward(0.2)(r)[0]
        return v

    return Style(
        length=with_fringe(base, 0.25, p["depth"]),
        comb=whorl(comb, 0.3, 0.4),
        cut=cut_below(-0.5, 0.0, front_y=p["fringe_height"]),
        lift=0.2, gravity=14.0, clearance=0.003, volume=p["volume"], jitter=0.08,
    )  # fmt: skip


def _curtain_bangs(p, seed):
    base = jittered(p["length"], 0.06, seed)

    def comb(r: Roots) -> np.ndarray:
        v = np.array(parted(0.0, down=0.8, back=0.25)(r), dtype=np.float64)
        front = front_region(r, 0.05)
        v[front] = np.stack(
            [
                np.sign(r.positions[front, 0]) * p["sweep"],
                -np.ones(front.sum()),
                0.6 * np.ones(front.sum()),
            ],
            -1,
        )
        return v

    return Style(
        length=with_fringe(base, p["bang_length"], 0.05),
        comb=comb, lift=0.25, gravity=14.0, clearance=0.003, volume=p["volume"], jitter=0.08,
        wave_amplitude=0.004, wave_period=0.1,
    )  # fmt: skip


def _undercut(p, seed):
    return Style(
        length=jittered(p["top"], 0.1, seed),
        comb=mixed(combed_back(0.1), parted(0.03, down=0.2, back=0.3), lambda r: np.full(len(r), p["side_sweep"])),
        bald=bald_sides(p["shave_height"], p["top_width"]),
        lift=0.12, comb_strength=40, comb_length=0.08, gravity=16.0, clearance=0.002,
        volume=0.006, jitter=0.08,
    )  # fmt: skip


def _mohawk(p, seed):
    return Style(
        length=jittered(p["length"], 0.12, seed),
        comb=mixed(radial(0.5), combed_back(0.3), lambda r: np.full(len(r), p["rake"])),
        bald=bald_outside_strip(p["width"]),
        lift=0.9, comb_strength=20, comb_length=0.1, gravity=p["droop"], stiff_length=0.1,
        clearance=0.002, volume=0.0, clump_size=0.05, clump_strength=p["spikiness"], jitter=0.1,
    )  # fmt: skip


def _receding(p, seed):
    return Style(
        length=layered(p["top"], p["sides"], 0.1, seed),
        comb=whorl(combed_back(0.0), 0.4, 0.5),
        bald=bald_receding(p["recession"], p["temples"], seed),
        lift=0.2, comb_strength=40, gravity=8.0, clearance=0.002, volume=0.006, jitter=0.15,
    )  # fmt: skip


def _crown_bald(p, seed):
    return Style(
        length=layered(p["top"], p["sides"], 0.1, seed),
        comb=fall(0.4),
        bald=union(bald_crown(p["crown_radius"], seed), bald_receding(p["recession"], 0.02, seed)),
        lift=0.2, gravity=10.0, clearance=0.002, volume=0.004, jitter=0.15, frizz=0.001,
    )  # fmt: skip


def _shag(p, seed):
    return Style(
        length=layered(p["top"], p["bottom"], 0.2, seed),
        comb=whorl(parted(0.0, down=0.6, back=0.15, front_forward=0.8), 0.4, 0.5),
        lift=0.2, gravity=22.0, clearance=0.004, volume=0.012,
        wave_amplitude=p["wave"], wave_period=0.07, clump_size=0.07, clump_strength=0.5,
        jitter=0.2, frizz=p["texture"],
    )  # fmt: skip


def _wolf_cut(p, seed):
    return Style(
        length=layered(p["top"], p["bottom"], 0.2, seed),
        comb=whorl(parted(0.0, down=0.5, back=0.1, front_forward=1.0), 0.5, 0.6),
        lift=0.3, gravity=18.0, clearance=0.005, volume=p["volume"],
        curl_radius=p["curl_radius"], curl_pitch=0.06, curl_start=0.05,
        clump_size=0.06, clump_strength=0.5, jitter=0.25, frizz=0.003,
    )  # fmt: skip


def _ponytail(p, seed):
    tie = (0.0, p["tie_height"], -0.12 - 0.01 * p["tie_height"] / 0.1)
    return Style(
        length=jittered(p["length"], 0.08, seed),
        comb=combed_back(0.2),
        lift=0.05, comb_strength=10, comb_length=0.03, gravity=14.0, clearance=0.0015,
        volume=0.004, attractor=Attractor(tie, "tail", p["tail_radius"], pull=120.0, gather=0.02),
        wave_amplitude=p["wave"], wave_period=0.09, jitter=0.05,
    )  # fmt: skip


def _bun(p, seed):
    centre = (0.0, p["height"], -0.095 - 0.02 * (0.1 - p["height"]) / 0.1)
    return Style(
        length=jittered(p["length"], 0.05, seed),
        comb=combed_back(0.3),
        lift=0.05, comb_strength=10, comb_length=0.03, gravity=6.0, clearance=0.0015,
        volume=0.004, attractor=Attractor(centre, "bun", p["radius"], pull=150.0, gather=0.02),
        jitter=0.04, frizz=p["messiness"],
    )  # fmt: skip


def _short_curly(p, seed):
    return Style(
        length=layered(p["top"], p["sides"], 0.1, seed),
        comb=whorl(fall(0.2), 0.4, 0.5),
        lift=0.5, gravity=6.0, clearance=0.004, volume=0.01,
        curl_radius=p["curl_radius"], curl_pitch=p["curl_pitch"], curl_start=0.01,
        clump_size=0.05, clump_strength=0.4, jitter=0.2, frizz=0.002,
    )  # fmt: skip


def _coily_short(p, seed):
    return Style(
        length=jittered(p["length"], 0.1, seed),
        comb=radial(0.1), lift=0.9, comb_strength=10, gravity=p["droop"], clearance=0.002,
        volume=0.0, curl_radius=p["curl_radius"], curl_pitch=p["curl_pitch"], curl_start=0.004,
        jitter=0.35, frizz=0.001, variation=0.25,
    )  # fmt: skip


def _spiky(p, seed):
    return Style(
        length=layered(p["top"], p["sides"], 0.15, seed),
        comb=mixed(radial(0.6), combed_back(0.4), lambda r: np.full(len(r), p["rake"])),
        lift=0.8, comb_strength=20, comb_length=0.05, gravity=1.5, stiff_length=0.08,
        clearance=0.001, volume=0.0, clump_size=p["spike_size"], clump_strength=0.9, jitter=0.15,
    )  # fmt: skip


_RECIPES = [
    Recipe("buzz", "clipper cut, 3-10 mm", {"length": (0.003, 0.01), "back": (0.0, 0.6), "flat": (0.3, 0.8), "jitter": (0.2, 0.5)}, _buzz),
    Recipe("crew", "short sides, slightly longer top", {"top": (0.02, 0.05), "sides": (0.008, 0.02), "back": (0.2, 0.9), "lift": (0.2, 0.5)}, _crew),
    Recipe("pixie", "cropped, textured, side-swept fringe", {"top": (0.05, 0.09), "sides": (0.02, 0.04), "part": (-0.04, 0.04), "volume": (0.004, 0.012), "texture": (0.001, 0.004)}, _pixie),
    Recipe("bob", "chin-length, blunt cut", {"cut_height": (-0.09, -0.04), "a_line": (-0.3, 0.3), "part": (-0.04, 0.04), "volume": (0.008, 0.02), "wave": (0.0, 0.006)}, _bob),
    Recipe("lob", "long bob to the collarbone", {"cut_height": (-0.17, -0.11), "a_line": (-0.3, 0.3), "part": (-0.04, 0.04), "volume": (0.008, 0.02), "wave": (0.0, 0.012), "wave_period": (0.06, 0.1)}, _lob),
    Recipe("shoulder_straight", "straight, shoulder length", {"length": (0.22, 0.32), "part": (-0.04, 0.04), "volume": (0.008, 0.018), "jitter": (0.03, 0.12)}, _shoulder_straight),
    Recipe("long_straight", "straight, past the shoulders", {"length": (0.42, 0.62), "part": (-0.04, 0.04), "volume": (0.008, 0.018), "jitter": (0.03, 0.12)}, _long_straight),
    Recipe("long_wavy", "long with loose waves", {"length": (0.38, 0.58), "part": (-0.04, 0.04), "wave": (0.005, 0.012), "wave_period": (0.07, 0.12), "clumping": (0.3, 0.7)}, _long_wavy),
    Recipe("shoulder_wavy", "shoulder length, loose spiral waves", {"length": (0.2, 0.3), "part": (-0.04, 0.04), "volume": (0.006, 0.016), "curl_radius": (0.003, 0.006), "curl_pitch": (0.045, 0.075)}, _shoulder_wavy),
    Recipe("long_curly", "long ringlet curls", {"length": (0.28, 0.45), "curl_radius": (0.008, 0.015), "curl_pitch": (0.03, 0.055), "volume": (0.015, 0.03)}, _long_curly),
    Recipe("afro", "coily hair grown out into a round shape", {"radius": (0.15, 0.21), "curl_radius": (0.003, 0.006), "curl_pitch": (0.008, 0.014), "droop": (0.0, 3.0), "frizz": (0.001, 0.004)}, _afro),
    Recipe("side_part", "medium length, deep side parting", {"top": (0.1, 0.18), "sides": (0.06, 0.12), "part": (0.025, 0.05), "volume": (0.006, 0.016)}, _side_part),
    Recipe("centre_part", "centre parting, hangs straight down", {"length": (0.2, 0.45), "down": (0.5, 1.2), "volume": (0.006, 0.016), "wave": (0.0, 0.008)}, _centre_part),
    Recipe("slicked_back", "combed straight back, close to the head", {"top": (0.08, 0.16), "sides": (0.04, 0.08), "up": (0.0, 0.3), "hold": (0.08, 0.2)}, _slicked_back),
    Recipe("quiff", "front swept up and back, short sides", {"top": (0.06, 0.1), "sides": (0.015, 0.035), "height": (0.6, 1.4), "droop": (1.0, 5.0)}, _quiff),
    Recipe("fringe", "straight bangs over the forehead", {"length": (0.2, 0.4), "fringe_height": (0.03, 0.06), "depth": (0.04, 0.07), "volume": (0.006, 0.016)}, _fringe),
    Recipe("curtain_bangs", "centre-parted bangs framing the face", {"length": (0.25, 0.45), "bang_length": (0.1, 0.16), "sweep": (0.5, 1.5), "volume": (0.006, 0.016)}, _curtain_bangs),
    Recipe("undercut", "shaved sides and back, long top", {"top": (0.08, 0.16), "shave_height": (0.05, 0.085), "top_width": (0.035, 0.055), "side_sweep": (0.0, 0.8)}, _undercut),
    Recipe("mohawk", "a standing central strip, shaved sides", {"length": (0.05, 0.14), "width": (0.015, 0.035), "rake": (0.0, 0.6), "droop": (0.0, 4.0), "spikiness": (0.2, 0.9)}, _mohawk),
    Recipe("receding", "short hair with a receding hairline", {"top": (0.03, 0.08), "sides": (0.015, 0.04), "recession": (0.01, 0.03), "temples": (0.01, 0.03)}, _receding),
    Recipe("crown_bald", "thinning crown, short around it", {"top": (0.02, 0.06), "sides": (0.015, 0.04), "crown_radius": (0.03, 0.06), "recession": (0.0, 0.02)}, _crown_bald),
    Recipe("shag", "choppy layers with texture", {"top": (0.08, 0.14), "bottom": (0.2, 0.32), "wave": (0.003, 0.01), "texture": (0.002, 0.006)}, _shag),
    Recipe("wolf_cut", "short voluminous crown, long layered back", {"top": (0.07, 0.12), "bottom": (0.25, 0.4), "volume": (0.015, 0.03), "curl_radius": (0.004, 0.01)}, _wolf_cut),
    Recipe("ponytail", "gathered at the back of the head", {"length": (0.35, 0.6), "tie_height": (0.02, 0.09), "tail_radius": (0.01, 0.025), "wave": (0.0, 0.01)}, _ponytail),
    Recipe("bun", "gathered into a coiled bun", {"length": (0.3, 0.45), "height": (0.03, 0.11), "radius": (0.025, 0.04), "messiness": (0.0, 0.004)}, _bun),
    Recipe("short_curly", "short, tight curls", {"top": (0.06, 0.12), "sides": (0.03, 0.06), "curl_radius": (0.004, 0.008), "curl_pitch": (0.012, 0.022)}, _short_curly),
    Recipe("coily_short", "short coily hair close to the head", {"length": (0.02, 0.05), "curl_radius": (0.003, 0.005), "curl_pitch": (0.005, 0.009), "droop": (0.0, 2.0)}, _coily_short),
    Recipe("spiky", "short, gelled into spikes", {"top": (0.04, 0.08), "sides": (0.015, 0.03), "rake": (0.0, 0.6), "spike_size": (0.03, 0.06)}, _spiky),
]  # fmt: skip

RECIPES: dict[str, Recipe] = {r.name: r for r in _RECIPES}
