"""The physical effects a simulation compiles in.

An effect that a scene does not ask for is compiled out of the kernels (``ti.static``),
not skipped at run time; a disabled effect gives the same numbers as the enabled effect
made inert (plasticity with eps_y = eps_b, fracture with eps_b = inf, damping with c = 0,
angles with lambda = 0).
"""
from __future__ import annotations

from dataclasses import dataclass

from .errors import InputError

#: every effect the engine knows, with what it simulates
EFFECTS = {
    "angles": "three-body corner-angle stiffness (gives the Poisson ratio)",
    "plasticity": "bond hardening between eps_y and eps_b with plastic strain",
    "fracture": "softening past the peak with fracture energy G_F and permanent failure "
                "(per cell, or per bond with regularization 'paper'); brittle corners (Eq. 5)",
    "damping": "mass-proportional damping C = c M",
}


@dataclass(frozen=True)
class Effects:
    angles: bool = True
    plasticity: bool = True
    fracture: bool = True
    damping: bool = False

    @classmethod
    def of(cls, effects) -> "Effects":
        """From an Effects, or an iterable of effect names such as ("angles", "fracture")."""
        if isinstance(effects, Effects):
            return effects
        if isinstance(effects, str):
            effects = [e for e in effects.replace("+", ",").split(",") if e.strip()]
        names = [str(e).strip() for e in effects]
        for n in names:
            if n not in EFFECTS:
                raise InputError("effects", f"unknown effect {n!r}; allowed: {', '.join(EFFECTS)}")
        return cls(**{k: (k in names) for k in EFFECTS})

    @property
    def names(self) -> tuple:
        return tuple(k for k in EFFECTS if getattr(self, k))

    def __str__(self):
        return "+".join(self.names) or "bonds"
