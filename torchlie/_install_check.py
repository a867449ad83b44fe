"""Import-time checks that this is torchlie-groups' ``torchlie`` package and that it is built.

The unrelated PyPI distribution named ``torchlie`` installs a package of the same import name;
with both in one environment their files overwrite or shadow each other, so an import of
``torchlie`` fails in confusing ways. :func:`check` names the problem and its fix instead.
Cost: one metadata look-up (~0.3 ms; torch has already imported importlib.metadata).
"""
import importlib
import importlib.metadata

DISTRIBUTION = "torchlie-groups"
OTHER_DISTRIBUTION = "torchlie"
BUILD_COMMAND = "pip install -e . --no-build-isolation"


def check_no_other_distribution() -> None:
    """Raise ImportError if PyPI's unrelated ``torchlie`` distribution is installed."""
    try:
        other = importlib.metadata.distribution(OTHER_DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        return
    name = other.metadata.get("Name") or OTHER_DISTRIBUTION
    raise ImportError(
        f"the distribution '{name}' version {other.version} (an unrelated project with the same "
        f"import name, installed at {other.locate_file('')}) is installed in this environment and "
        f"conflicts with {DISTRIBUTION}'s 'torchlie' package. Fix: `pip uninstall {OTHER_DISTRIBUTION}`, "
        f"then reinstall {DISTRIBUTION} (`pip install --force-reinstall --no-deps {DISTRIBUTION}`, or "
        f"`{BUILD_COMMAND}` in a source checkout)."
    )


def check_extension(package: str = "torchlie") -> None:
    """Import the compiled extension ``<package>._C``; raise an ImportError saying how to build it."""
    import torch  # noqa: F401  (the extension links against libtorch: load it first)

    try:
        importlib.import_module(f"{package}._C")
    except ModuleNotFoundError as e:
        if e.name != f"{package}._C":
            raise
        raise ImportError(
            f"torchlie's C++ extension ({package}._C) is not built. Build it from the source "
            f"checkout with `{BUILD_COMMAND}` (the extension compiles against the installed torch)."
        ) from e
    except (ImportError, OSError) as e:
        raise ImportError(
            f"torchlie's C++ extension ({package}._C) is present but could not be loaded ({e}); it "
            f"was probably built against another torch (installed: {torch.__version__}). Rebuild it "
            f"with `{BUILD_COMMAND}` in the source checkout, or reinstall {DISTRIBUTION}."
        ) from e


def check(package: str = "torchlie") -> None:
    check_no_other_distribution()
    check_extension(package)
