"""Persistent lift: the lift does not stop at v_c. The force-driven rise per stroke is regime A's
closed form (Eq. RiseHA, the lift integrated over the whole stroke) in every regime; fluidisation
above v_c(h) only adds the sinking (Eq. Hsink).

Why: the paper lets the stroke unjam the material ahead of the AO above v_c, so that the lift of
the jammed zone stops after t = tau and the rise of a B stroke is only the part of the lift before
it (Eq. RiseHBC). The lab DEM's peak resistance reaches a plateau (the paper's sign of
fluidisation) at speeds where its runs still rise; a model whose lift stops at v_c can only fit
them by moving v_c above every stroke (docs/equations.md). Here the zone ahead re-forms in each stroke
and keeps lifting while the layer around the AO is fluidised: v_c decides where the AO can also
sink, not where it stops rising.
"""

from __future__ import annotations

from typing import ClassVar

from ._base import Mechanism

__all__ = ["PersistentLift"]


class PersistentLift(Mechanism):
    """The rise per stroke is regime A's closed form in every regime (no fields).

    Its lift integrand would be regime A's over the whole stroke, which `Model.lift_acceleration`
    does not build: no lift integrand."""

    NAME: ClassVar[str] = "persistent"

    def select_rise(self, rise, rise_a):
        del rise  # unused: regime A's rise replaces the A/B blend
        return rise_a

    def lift_factor(self, st, h, amplitude, params):
        raise NotImplementedError("persistent lift integrates regime A's lift over the whole stroke in every regime")
