"""The methods of the paper's comparison (Table V) that `train --method` selects.

A method says which networks the policies have (C4-equivariant, or plain convolutions
trained on 8x augmented data), whether a supporting policy is trained on top of the frozen
main one, and with which reward. A supporting method freezes the main policy of its
single-policy counterpart (`main_label`): M-S-Equi and M-S-Equi-Scene an M-Equi main,
M-S-Norm-Aug an M-Norm-Aug main.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from learning.agent import AgentConfig


class MethodError(ValueError):
    """A method this build does not know, or one that cannot do what was asked."""


@dataclass(frozen=True)
class Method:
    name: str  # as `--method` spells it
    label: str  # as Table V and the evaluation report name it
    main_label: str  # the single-policy method whose main policy it uses
    equivariant: bool  # C4 networks; else plain ones on 8x augmented batches
    support: bool  # a supporting policy after the main one
    support_reward: str = "value"  # "value" (eq. 1-3) or "scene"
    summary: str = ""
    # VPG: both policies from scratch, trained together (app.training.parallel), the one whose best
    # Q-value is higher acting (learning.selector.ValueSelector), judged by its last weights
    parallel: bool = False

    def agent(self, config: AgentConfig) -> AgentConfig:
        """A policy's agent under this method's networks."""
        if self.equivariant:
            return config
        return replace(config, augment=True, net=replace(config.net, equivariant=False))

    @property
    def stages(self) -> tuple[str, ...]:
        return ("main", "support") if self.support else ("main",)

    @property
    def compares_values(self) -> bool:
        return self.parallel


METHODS = {
    m.name: m
    for m in (
        Method(
            "m-equi",
            "M-Equi",
            "M-Equi",
            True,
            False,
            summary="the C4-equivariant main policy alone",
        ),
        Method(
            "m-s-equi",
            "M-S-Equi",
            "M-Equi",
            True,
            True,
            summary="M-Equi frozen + a C4-equivariant supporting policy, value reward (eq. 1-3)",
        ),
        Method(
            "m-s-equi-scene",
            "M-S-Equi-Scene",
            "M-Equi",
            True,
            True,
            "scene",
            summary="as M-S-Equi with the scene-change reward",
        ),
        Method(
            "m-norm-aug",
            "M-Norm-Aug",
            "M-Norm-Aug",
            False,
            False,
            summary="the main policy alone, plain CNNs of the same size, 8x augmentation",
        ),
        Method(
            "m-s-norm-aug",
            "M-S-Norm-Aug",
            "M-Norm-Aug",
            False,
            True,
            summary="M-Norm-Aug frozen + a plain, 8x augmented supporting policy, value reward",
        ),
        Method(
            "vpg-equi",
            "VPG-Equi",
            "VPG-Equi",
            True,
            True,
            "scene",
            summary="VPG: both C4 policies from scratch, in parallel, scene-change reward; "
            "the higher best Q-value acts; twice the samples; judged at its last checkpoint",
            parallel=True,
        ),
    )
}
DEFAULT_METHOD = "m-s-equi"


def get_method(name: str) -> Method:
    try:
        return METHODS[name]
    except KeyError:
        raise MethodError(f"unknown method {name!r}; choose one of: {', '.join(METHODS)}") from None
