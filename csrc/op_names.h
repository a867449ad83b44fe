// The group keys of the op names torchlie::<key>_<op> (csrc/ops.cpp defines the schemas,
// csrc/impl_<key>.cpp the CPU kernels, csrc/autograd.cpp the Autograd kernels).
#pragma once

namespace torchlie {

inline constexpr const char* kGroupKeys[] = {"so2", "se2", "sim2", "aff2", "sl3", "so3", "se3", "sim3"};

}  // namespace torchlie
