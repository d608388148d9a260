"""Render the LIGGGHTS input decks (templates in `templates/`) for a `DEMConfig`."""

from __future__ import annotations

import hashlib
import math
import string
from importlib import resources

from .presets import DEMConfig

__all__ = ["settle_deck", "oscillate_deck", "deck_hash", "liggghts_seeds"]


def _template(name: str) -> string.Template:
    return string.Template(resources.files(__package__).joinpath("templates", name).read_text())


def _next_prime(n: int) -> int:
    def is_prime(k: int) -> bool:
        return k > 1 and all(k % d for d in range(2, math.isqrt(k) + 1))

    while not is_prime(n):
        n += 1
    return n


def liggghts_seeds(seed: int) -> tuple[int, int, int]:
    """Three distinct primes > 10000 (LIGGGHTS requires them) derived from `seed`."""
    base = 10007 + 1009 * int(seed)
    first = _next_prime(base)
    second = _next_prime(first + 1)
    return first, second, _next_prime(second + 1)


def _common(cfg: DEMConfig, processors: int) -> dict:
    return dict(
        processors=f"{processors} 1 1",
        skin=0.015,
        binsize=0.04 if cfg.ao_radius >= 0.04 else 0.02,
        youngs=cfg.youngs,
        poisson=cfg.poisson,
        restitution=cfg.restitution,
        friction=cfg.friction,
        dt=cfg.dt,
    )


def z_ao_initial(cfg: DEMConfig) -> float:
    """Height of the AO centre above the floor when it is placed, m (target surface − h0)."""
    return cfg.bed_depth - cfg.h0


def settle_deck(cfg: DEMConfig, restart_file: str, dump_file: str, processors: int = 1) -> str:
    """The pour-and-settle deck. The AO is frozen at `bed_depth - h0` above the floor."""
    s1, s2, s3 = liggghts_seeds(cfg.seed)
    zmax = 2.4 * cfg.bed_depth + 4 * cfg.grain_radius
    steps = max(1, int(round(cfg.settle_time / cfg.dt)))
    return _template("settle.in").substitute(
        _common(cfg, processors),
        xlo=-cfg.box_x / 2, xhi=cfg.box_x / 2, ylo=-cfg.box_y / 2, yhi=cfg.box_y / 2,
        zmax=zmax, z_ao=z_ao_initial(cfg), ao_diameter=2 * cfg.ao_radius, ao_density=cfg.ao_density,
        seed_template=s1, seed_distribution=s2, seed_insert=s3,
        grain_density=cfg.grain_density, grain_radius=cfg.grain_radius,
        ins_zlo=2 * cfg.grain_radius, ins_zhi=zmax - 2 * cfg.grain_radius, n_grains=cfg.grains,
        exclusion_radius=cfg.ao_radius + cfg.grain_radius,
        settle_steps=steps, max_settle_loops=20, settle_loop_steps=max(1, steps // 5),
        ke_threshold=cfg.ke_threshold, dump_file=dump_file, restart_file=restart_file,
    )  # fmt: skip


def oscillate_deck(
    cfg: DEMConfig,
    amplitude: float,
    frequency: float,
    restart_in: str,
    restart_out: str,
    ao_file: str,
    step_start: int,
    n_steps: int,
    chunk: int,
    processors: int = 1,
) -> str:
    """One restart chunk of the oscillation, steps `step_start .. step_start + n_steps`."""
    omega = 2 * math.pi * frequency
    return _template("oscillate.in").substitute(
        _common(cfg, processors),
        restart_in=restart_in, restart_out=restart_out, ao_file=ao_file,
        amplitude=repr(float(amplitude)), omega=repr(omega),
        print_every=cfg.print_every, thermo_every=max(cfg.print_every, 2000),
        n_steps=n_steps, chunk=chunk, step_start=step_start, step_end=step_start + n_steps,
    )  # fmt: skip


def deck_hash(*decks: str) -> str:
    """SHA-256 of the rendered decks (provenance)."""
    h = hashlib.sha256()
    for d in decks:
        h.update(d.encode())
    return h.hexdigest()
