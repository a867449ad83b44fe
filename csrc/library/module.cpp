// The Python module torchlie._C: importing it runs the static registrations of the library
// (schemas, CPU and Autograd kernels); its attributes say which bodies the vectorised kernels run
// (simd/dispatch.h): simd_avx2 (AVX2+FMA or AVX-512) and simd_avx512; its functions control the
// output cache (memory/output_cache.h).
#include <Python.h>

#include "memory/output_cache.h"
#include "simd/dispatch.h"

namespace {

// torchlie.output_cache_info() / set_output_cache_limit() / empty_output_cache() (memory/output_cache.h)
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
