"""Build torchlie's C++/ATen CPU kernels (torchlie._C); the package metadata is in pyproject.toml.

    pip install -e . --no-build-isolation      # uses the torch already installed

TORCHLIE_SANITIZE=1 builds with AddressSanitizer + UndefinedBehaviorSanitizer (see README).
"""
import glob
import os
import sys
import sysconfig

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

ROOT = os.path.dirname(os.path.abspath(__file__))

sanitize = os.environ.get("TORCHLIE_SANITIZE", "0") == "1"
# -fopenmp at compile AND link time: without it ATen's at::parallel_for (a header template)
# silently runs on one thread.
# -g0: Python's own flags add -g; the debug information of the kernels' templates would be most
# of the extension's size and a large part of its compile time.
# -Wno-psabi: SE3's lane bodies (no target attribute of their own: they are always inlined into
# the AVX2 and AVX-512 instances) call staging functions that return 256-bit vectors; GCC warns
# about the calling convention of such a call as written, a call that inlining removes.
cxx = ["-O3", "-g0", "-fopenmp", "-fno-math-errno", "-Wno-unused-parameter", "-Wno-psabi"]
link = ["-fopenmp"]
if sanitize:
    # -O0: the unrolled lane kernels take minutes per file to instrument and optimise at -O1, a
    # few seconds at -O0; -g1: line tables for the reports' stack traces.
    cxx = ["-O0", "-g1", "-fopenmp", "-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-Wno-psabi"]
    link = ["-fopenmp", "-fsanitize=address,undefined"]


# One compile job per CPU unless MAX_JOBS says otherwise: ninja's default (CPUs + 2) runs more
# compilers than cores, and these template-heavy units then contend for caches and memory
# (docs/performance-notes.md, "Build").
if "MAX_JOBS" not in os.environ:
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    os.environ["MAX_JOBS"] = str(cpus)

# Every source under csrc/, whatever its subfolder; headers are included relative to csrc/.
sources = sorted(glob.glob("csrc/**/*.cpp", recursive=True))


class TorchlieBuildExtension(build_ext):
    """build_ext: setuptools' own until it runs, then torch's BuildExtension (ninja, torch's flags).

    Object files are kept in build/temp.<platform>-<python>[-sanitize]/ (a sanitizer build's
    module in build/lib.<platform>-<python>-sanitize/) under this folder, also for editable
    installs (whose build otherwise runs in a fresh temporary folder), so a rebuild recompiles
    only the sources whose inputs changed.

    torch is imported by run() only: pip loads setup.py once for the package's metadata (which
    also asks build_ext for the extension's sources) and once for the build, and importing torch
    takes seconds.
    """

    def finalize_options(self):
        super().finalize_options()
        tag = f"{sysconfig.get_platform()}-{sys.implementation.cache_tag}" + ("-sanitize" if sanitize else "")
        self.build_temp = os.path.join(ROOT, "build", "temp." + tag)
        if sanitize:
            # the linked module too: a sanitizer build never leaves its module where a later
            # plain build would find it up to date and copy it into the package
            self.build_lib = os.path.join(ROOT, "build", "lib." + tag)

    def run(self):
        from torch.utils.cpp_extension import BuildExtension, CppExtension

        # each extension completed by torch's CppExtension: torch's include and library paths
        # and libraries (in place: this command and the editable wheel hold these objects)
        for ext in self.extensions:
            complete = CppExtension(
                ext.name,
                ext.sources,
                include_dirs=[os.path.join(ROOT, "csrc")],
                extra_compile_args={"cxx": cxx},
                extra_link_args=link,
            )
            vars(ext).update(vars(complete))
        # torch's command with this one's finalised options (output folders, inplace, editable
        # mode, the extensions); force as BuildExtension.finalize_options sets it: ninja decides
        # what is out of date, headers included
        command = BuildExtension(self.distribution)
        vars(command).update(vars(self))
        command.force = command.force or command.use_ninja
        command.run()


setup(ext_modules=[Extension("torchlie._C", sources)], cmdclass={"build_ext": TorchlieBuildExtension})
