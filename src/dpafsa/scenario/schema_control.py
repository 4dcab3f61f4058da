"""Scenario sections of the controller: allocation, sensing, field, control, escape.

Part of :mod:`dpafsa.scenario.schema` (re-exported there); split by section.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, Strict, create_model, model_validator

from dpafsa.allocation.milp import MilpParams
from dpafsa.control.consensus import ConsensusGains
from dpafsa.control.escape import EscapeParams
from dpafsa.scenario._schema_base import (
    Bool,
    Float,
    Int,
    NonNegFloat,
    PosFloat,
    _mirror_fields,
    _Model,
    _run_core,
)
from dpafsa.scenario.errors import FieldError
from dpafsa.sensing import SensingParams
from dpafsa.sensing.params import COMPENSATIONS


# ----------------------------------------------------------------------------- allocation
class SAConfig(_Model):
    """Simulated annealing (Eq. 5, Table 2; MODEL.md sec. 6)."""

    t_initial: PosFloat = Field(500.0, description="T_c (Table 2)")
    cooling: Float = Field(0.95, gt=0, lt=1, description="annealing coefficient k (Table 2)")
    inner_iterations: Int = Field(100, ge=1, description="L_iter (Table 2)")
    t_min: PosFloat = Field(1e-3, description="stop temperature; not in the paper")
    move_probabilities: Annotated[
        list[Annotated[float, Strict(), Field(ge=0)]], Field(min_length=3, max_length=3)
    ] = Field(
        default_factory=lambda: [1 / 3, 1 / 3, 1 / 3],
        description="swap, reversal, insertion (Fig. 3); not in the paper",
    )
    certify: bool = Field(
        True,
        description="skip an event's moves where the warm start is proven to be the "
        "anneal's answer (same slots and draws); not in the paper, false runs every move",
    )

    @model_validator(mode="after")
    def _check(self) -> SAConfig:
        if self.t_min >= self.t_initial:
            raise FieldError("t_min", f"{self.t_min} must be < t_initial = {self.t_initial}")
        total = math.fsum(self.move_probabilities)
        if abs(total - 1.0) > 1e-9:
            raise FieldError("move_probabilities", f"sum to {total:.6g}; they must sum to 1")
        return self


class SwitchingConfig(_Model):
    """Switching cost of the consistent allocators (``consistent``, ``sa-penalised``); not in
    the paper.

    The allocation minimises Eq. 4 plus ``price_m`` per vehicle that changes slot
    and keeps the previous assignment unless the penalised total improves by more
    than ``margin_m`` (:mod:`dpafsa.allocation.consistent`).  Used only by the
    methods ``consistent-dp`` and ``dpaf-sa-penalised``.
    """

    price_m: NonNegFloat = Field(
        1.0,
        description="price per vehicle that changes slot [m of Eq. 4 cost]; not in the paper; "
        "our default 1 m: a switch must save more than the ~1 m position uncertainty of a "
        "GPS-class estimator (paper-obstacles-noisy), so noise alone does not buy one",
    )
    margin_m: NonNegFloat = Field(
        0.0,
        description="hysteresis margin on the penalised total [m]; not in the paper; our "
        "default 0: the price alone decides",
    )


class _MILPBase(_Model):
    """Receding-horizon MILP baseline (ref. [18]); not in the paper's text.

    The fields and defaults mirror :class:`dpafsa.allocation.milp.MilpParams`
    (horizon_steps, plan_dt_s, time_limit_s, mip_rel_gap, ...; the defaults
    live there) and its own checks run on validation.
    """

    @model_validator(mode="after")
    def _check(self):
        _run_core(self, MilpParams, "milp")
        return self

    def params(self) -> dict:
        return self.model_dump()


MILPConfig = create_model(
    "MILPConfig", __base__=_MILPBase, __module__=__name__, **_mirror_fields(MilpParams)
)


class AllocationConfig(_Model):
    """The allocation layer (Eq. 4)."""

    period_s: NonNegFloat = Field(
        0.1, description="time between reallocations [s], 0 = every step; not in the paper"
    )
    centre: Literal["method", "centroid", "leader"] = Field(
        "method",
        description="reference of the cost matrix: method = the method preset's reading "
        "(MethodSpec.centre; dpaf-sa: centroid, hungarian-dp/static/milp: leader, "
        "docs/MODEL.md), centroid = the swarm centroid (Eq. 4's dynamic virtual centre), "
        "leader = the virtual leader's slots; centroid/leader override the preset. Our "
        "default: method, because the paper gives the dynamic virtual centre to DPAF-SA only",
    )
    planar_centre: Bool = Field(
        False, description="x-y centroid only (as printed) instead of 3-D; our default 3-D"
    )
    sa: SAConfig = Field(default_factory=SAConfig)
    milp: MILPConfig = Field(default_factory=MILPConfig)
    switching: SwitchingConfig = Field(default_factory=SwitchingConfig)


# ----------------------------------------------------------------------------- sensing
class _SensingBase(_Model):
    """What the controller sees (dpafsa.sensing: noise, latency, loss); not in the paper.

    The fields and defaults mirror :class:`dpafsa.sensing.SensingParams` (the
    defaults, all "exact state", live there; its own checks run on validation):
    position_sigma_m, velocity_sigma_mps, vertical_scale, bias_sigma_m,
    bias_tau_s, measurement_rate_hz, neighbour_latency_s, neighbour_loss,
    neighbour_compensation.  The metrics always use the true state.
    """

    @model_validator(mode="after")
    def _check(self):
        _run_core(self, SensingParams, "sensing")
        return self

    def params(self) -> SensingParams:
        return SensingParams(**self.model_dump())


SensingConfig = create_model(
    "SensingConfig",
    __base__=_SensingBase,
    __module__=__name__,
    **{
        **_mirror_fields(SensingParams),
        # a closed choice: a Literal, so a bad value's error lists the allowed ones
        "neighbour_compensation": (
            Literal[COMPENSATIONS],  # type: ignore[valid-type]
            SensingParams.neighbour_compensation,
        ),
    },
)


# ----------------------------------------------------------------------------- field
class ClassicParams(_Model):
    k_r: PosFloat = Field(1000.0, description="Eq. 6 gain k_r; not in the paper")


class CotangentParams(_Model):
    k: PosFloat = Field(5.0, description="Eq. 7 gain k; not in the paper")


class FieldConfig(_Model):
    """Repulsive potential fields (Eq. 6, Eq. 7); influence distances R_o (Sec. 3.2)."""

    influence_uav_m: PosFloat = Field(8.0, description="R_o for UAV pairs [m]; not in the paper")
    influence_obs_m: PosFloat = Field(15.0, description="R_o for obstacles [m]; not in the paper")
    classic: ClassicParams = Field(default_factory=ClassicParams)
    cotangent: CotangentParams = Field(default_factory=CotangentParams)
    params: dict[str, Float] = Field(
        default_factory=dict,
        description="parameters of a registered plug-in field (run.field other than classic "
        "and cotangent), passed to its class together with influence_uav_m, influence_obs_m "
        "and r_o_m (vehicles.radius_m) where the class accepts them; empty by default",
    )


# ----------------------------------------------------------------------------- control
#: methods whose Eq. 8 tracks the dynamic virtual centre (``control.virtual_centre_for``)
VIRTUAL_CENTRE_FOR = ("dpaf-sa", "all")

#: the scenario keys of the control section that are not ConsensusGains fields
_REFERENCE_KEYS = ("virtual_centre_weight", "virtual_centre_for")


class _ControlBase(_Model):
    """Gains of Eq. 8.  Not in the paper: placeholders, to be tuned (kept only here).

    k_u1 : position consensus and leader pinning; k_u2 : velocity damping;
    k_u3 : repulsive force; k_u0 : the pinning term's own gain (null: k_u1).
    Further options mirror the defaulted fields of
    :class:`dpafsa.control.consensus.ConsensusGains` (e.g. ``saturate_consensus``).
    ``virtual_centre_weight`` / ``virtual_centre_for``: the reference Eq. 8 tracks
    (:func:`dpafsa.control.pipeline.tracked_reference`; the build gives each method
    its weight, ``Problem.virtual_centre_weight``).
    """

    k_u1: PosFloat = Field(0.5, description="position consensus / pinning gain; not in the paper")
    k_u2: PosFloat = Field(1.4, description="velocity damping gain; not in the paper")
    k_u3: NonNegFloat = Field(3.0, description="repulsive-force gain; not in the paper")
    k_u0: PosFloat | None = Field(
        None,
        description="gain of the leader (pinning) term a_i0 (p_i - p_0 - c_i) of Eq. 8 alone; "
        "null = k_u1, Eq. 8 as printed (docs/MODEL.md sec. 8); not in the paper; reading "
        "option (docs/MODEL.md sec. 18); our default: null",
    )
    virtual_centre_weight: Float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="w in [0, 1]: Eq. 8 tracks r = p_0 + w (cbar - p_0) and v_r = v_0 + "
        "w (vbar - v_0) in x and y (z stays the leader's; Eq. 4's centre is (x_c, y_c)) "
        "instead of the leader's p_0, v_0, with cbar, vbar the mean position and velocity of "
        "the alive vehicles as the controller sees them; used by the pinned term, the slot "
        "offsets, the damping, the escape's goal and MILP plan offsets; the allocation keeps "
        "allocation.centre; not in the paper; reading option (docs/MODEL.md sec. 18); our "
        "default: 0 (the leader, as before)",
    )
    virtual_centre_for: Literal[VIRTUAL_CENTRE_FOR] = Field(  # type: ignore[valid-type]
        "dpaf-sa",
        description="which methods' Eq. 8 uses virtual_centre_weight: dpaf-sa = the presets "
        "that carry the dynamic virtual centre (MethodSpec.virtual_centre: dpaf-sa, "
        "dpaf-sa-penalised; plug-ins not unless they set it), the others fly the leader; all "
        "= every method; not in the paper; reading option (docs/MODEL.md sec. 18); our "
        "default: dpaf-sa (Sec. 4.2 gives the adjusted virtual leader to DPAF-SA)",
    )

    @model_validator(mode="after")
    def _check(self):
        _run_core(self, ConsensusGains, "control", exclude=_REFERENCE_KEYS)
        return self

    def gains(self) -> ConsensusGains:
        """The Eq. 8 gains (:class:`ConsensusGains`; the virtual-centre keys are not gains)."""
        return ConsensusGains(**self.model_dump(exclude=set(_REFERENCE_KEYS)))

    def virtual_centre_weight_for(self, uses_virtual_centre: bool) -> float:
        """The weight a method's law uses: ``virtual_centre_weight`` when the method carries
        the dynamic virtual centre (``MethodSpec.virtual_centre``) or
        ``virtual_centre_for`` is ``all``, else 0."""
        on = self.virtual_centre_for == "all" or bool(uses_virtual_centre)
        return float(self.virtual_centre_weight) if on else 0.0


ControlConfig = create_model(
    "ControlConfig",
    __base__=_ControlBase,
    __module__=__name__,
    **_mirror_fields(ConsensusGains, skip=("k_u1", "k_u2", "k_u3", "k_u0")),
)


class _EscapeBase(_Model):
    """Local-minimum escape (dpafsa.control.escape, MODEL.md sec. 9); not in the paper.

    Used only when the method enables escape (dpaf-sa).  The fields and their
    defaults mirror :class:`dpafsa.control.escape.EscapeParams` exactly (the
    defaults live there); its own checks run on validation.
    """

    @model_validator(mode="after")
    def _check(self):
        _run_core(self, EscapeParams, "escape")
        return self

    def params(self) -> EscapeParams:
        return EscapeParams(**self.model_dump())


EscapeConfig = create_model(
    "EscapeConfig", __base__=_EscapeBase, __module__=__name__, **_mirror_fields(EscapeParams)
)
