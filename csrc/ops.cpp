// Operator schemas: one TORCH_LIBRARY block for the whole library. For every group key
// (so2, se2, sim2, aff2, sl3, so3, se3, sim3) the ops torchlie::<key>_<op> are defined here;
// their CPU kernels are registered in csrc/impl_<key>.cpp (one translation unit per group so
// the build compiles in parallel), their fake kernels in torchlie/_ops.py.
#include <torch/library.h>

#include <string>

#include "op_names.h"

namespace {

// op suffix and signature (after the name)
const char* kSignatures[][2] = {
    {"exp", "(Tensor v) -> Tensor"},
    {"exp_backward", "(Tensor v, Tensor X, Tensor grad) -> Tensor"},
    {"log", "(Tensor X) -> Tensor"},
    {"log_backward", "(Tensor X, Tensor v, Tensor grad) -> Tensor"},
    {"inv", "(Tensor X) -> Tensor"},
    {"inv_backward", "(Tensor Y, Tensor grad) -> Tensor"},
    {"compose", "(Tensor X, Tensor Y) -> Tensor"},
    {"compose_backward", "(Tensor X, Tensor Y, Tensor grad) -> (Tensor, Tensor)"},
    {"act", "(Tensor X, Tensor p) -> Tensor"},
    {"act_backward", "(Tensor X, Tensor p, Tensor grad) -> (Tensor, Tensor)"},
    {"act_jacobian", "(Tensor X, Tensor p) -> Tensor"},
    {"act_jacobian_backward", "(Tensor X, Tensor p, Tensor grad) -> (Tensor, Tensor)"},
    {"adjoint", "(Tensor X) -> Tensor"},
    {"adjoint_backward", "(Tensor X, Tensor grad) -> Tensor"},
    {"adjoint_apply", "(Tensor X, Tensor a) -> Tensor"},
    {"adjoint_apply_backward", "(Tensor X, Tensor a, Tensor grad) -> (Tensor, Tensor)"},
    {"adjoint_transpose_apply", "(Tensor X, Tensor w) -> Tensor"},
    {"adjoint_transpose_apply_backward", "(Tensor X, Tensor w, Tensor grad) -> (Tensor, Tensor)"},
    {"jacobian", "(Tensor v, int kind) -> Tensor"},
    {"jacobian_backward", "(Tensor v, Tensor grad, int kind) -> Tensor"},
    {"act_normal_equations", "(Tensor X, Tensor p, Tensor target, Tensor weight) -> (Tensor, Tensor, Tensor)"},
};

}  // namespace

TORCH_LIBRARY(torchlie, m) {
  for (const char* key : torchlie::kGroupKeys)
    for (const auto& sig : kSignatures) m.def((std::string(key) + "_" + sig[0] + sig[1]).c_str());
  // The differentiable backward of any op of any group (group key, op name as in the schemas
  // above, the backward op's tensor arguments, the jacobian kind or 0): what the Autograd
  // kernels (csrc/autograd.cpp) call when a backward runs with grad mode on. Its one kernel is
  // CompositeImplicitAutograd, in Python (torchlie/_ops.py): the formulas of reference.py.
  m.def("reference_backward(str group, str op, Tensor[] args, int kind) -> Tensor[]");
}

// torchlie._C is imported to run the static registrations above; its attributes say which bodies
// the vectorised kernels run (vec_math.h): simd_avx2 (AVX2+FMA or AVX-512) and simd_avx512; its
// functions control the output cache (output_cache.h).
#include <Python.h>

#include "output_cache.h"
#include "vec_math.h"

namespace {

// torchlie.output_cache_info() / set_output_cache_limit() / empty_output_cache() (output_cache.h)
PyObject* py_output_cache_info(PyObject*, PyObject*) {
  const torchlie::OutputCacheInfo i = torchlie::output_cache_info();
  return Py_BuildValue("{s:K,s:K,s:K,s:K,s:K,s:K}", "limit_bytes", (unsigned long long)i.limit_bytes,
                       "cached_bytes", (unsigned long long)i.cached_bytes, "cached_blocks",
                       (unsigned long long)i.cached_blocks, "live_bytes", (unsigned long long)i.live_bytes, "hits",
                       (unsigned long long)i.hits, "misses", (unsigned long long)i.misses);
}

PyObject* py_set_output_cache_limit(PyObject*, PyObject* arg) {
  const unsigned long long bytes = PyLong_AsUnsignedLongLong(arg);
  if (PyErr_Occurred()) return nullptr;
  return PyLong_FromUnsignedLongLong(torchlie::set_output_cache_limit(static_cast<std::size_t>(bytes)));
}

PyObject* py_empty_output_cache(PyObject*, PyObject*) {
  torchlie::empty_output_cache();
  Py_RETURN_NONE;
}

PyMethodDef kMethods[] = {
    {"output_cache_info", py_output_cache_info, METH_NOARGS, nullptr},
    {"set_output_cache_limit", py_set_output_cache_limit, METH_O, nullptr},
    {"empty_output_cache", py_empty_output_cache, METH_NOARGS, nullptr},
    {nullptr, nullptr, 0, nullptr},
};

}  // namespace

extern "C" PyObject* PyInit__C(void) {
  static struct PyModuleDef module_def = {PyModuleDef_HEAD_INIT, "_C", nullptr, -1, kMethods};
  PyObject* m = PyModule_Create(&module_def);
  if (m && (PyModule_AddIntConstant(m, "simd_avx2", torchlie::cpu_has_avx2_fma() ? 1 : 0) < 0 ||
            PyModule_AddIntConstant(m, "simd_avx512", torchlie::cpu_has_avx512() ? 1 : 0) < 0)) {
    Py_DECREF(m);
    return nullptr;
  }
  return m;
}
