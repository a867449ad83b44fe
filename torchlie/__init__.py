"""torchlie: batched, differentiable matrix Lie groups for PyTorch.

Eight groups of Eade's "Lie Groups for Computer Vision", each a namespace object:

    import torchlie
    X = torchlie.SE3.exp(v)          # (..., 6) -> (..., 4, 4)
    v = torchlie.SE3.log(X)

CPU tensors run fused C++/ATen kernels (torch.ops.torchlie.*) with analytic backward passes;
other devices run the pure-PyTorch reference (torchlie.reference) of the same math. Large CPU
outputs reuse freed blocks (torchlie.output_cache_info / set_output_cache_limit).
"""
from ._version import __version__
from . import _install_check

_install_check.check()  # raises ImportError if PyPI's unrelated `torchlie` is installed, or _C is not built

from ._groups import GROUPS, GroupInfo
from ._group import LieGroup
from ._checking import checking, set_checking
from . import reference
from ._memory import empty_output_cache, output_cache_info, set_output_cache_limit
from ._estimation import hartley_normalize, solve_spd

SO2 = LieGroup(GROUPS["SO2"])
SE2 = LieGroup(GROUPS["SE2"])
Sim2 = LieGroup(GROUPS["Sim2"])
Aff2 = LieGroup(GROUPS["Aff2"])
SL3 = LieGroup(GROUPS["SL3"])
SO3 = LieGroup(GROUPS["SO3"])
SE3 = LieGroup(GROUPS["SE3"])
Sim3 = LieGroup(GROUPS["Sim3"])

ALL_GROUPS = (SO2, SE2, Sim2, Aff2, SL3, SO3, SE3, Sim3)

__all__ = ["SO2", "SE2", "Sim2", "Aff2", "SL3", "SO3", "SE3", "Sim3", "ALL_GROUPS", "LieGroup", "GroupInfo",
           "checking", "set_checking", "reference", "output_cache_info", "set_output_cache_limit",
           "empty_output_cache", "hartley_normalize", "solve_spd"]
