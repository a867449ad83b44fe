"""Build torchlie's C++/ATen CPU kernels.

    pip install -e . --no-build-isolation      # uses the torch already installed

TORCHLIE_SANITIZE=1 builds with AddressSanitizer + UndefinedBehaviorSanitizer (see README).
"""
import glob
import os

from setuptools import find_packages, setup
from torch.utils.cpp_extension import BuildExtension, CppExtension

sanitize = os.environ.get("TORCHLIE_SANITIZE", "0") == "1"
# -fopenmp at compile AND link time: without it ATen's at::parallel_for (a header template)
# silently runs on one thread.
cxx = ["-O3", "-fopenmp", "-fno-math-errno", "-Wno-unused-parameter"]
link = ["-fopenmp"]
if sanitize:
    cxx = ["-O1", "-g", "-fopenmp", "-fsanitize=address,undefined", "-fno-omit-frame-pointer"]
    link = ["-fopenmp", "-fsanitize=address,undefined"]

setup(
    name="torchlie-groups",
    version="0.1.0",
    description="Batched, differentiable matrix Lie groups (SO2, SE2, Sim2, Aff2, SL3, SO3, SE3, Sim3) "
    "for PyTorch with fused C++ CPU kernels",
    packages=find_packages(include=["torchlie", "torchlie.*"]),
    ext_modules=[
        CppExtension(
            "torchlie._C",
            sorted(glob.glob("csrc/**/*.cpp", recursive=True)),
            include_dirs=[os.path.abspath("csrc")],
            extra_compile_args={"cxx": cxx},
            extra_link_args=link,
        )
    ],
    cmdclass={"build_ext": BuildExtension},
    python_requires=">=3.9",
    install_requires=["torch"],
)
