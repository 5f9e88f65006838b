"""What every Python test of the project needs first: where the sources,
the binaries and the scratch folder are (CTest sets HULLCAP_SOURCE_DIR,
HULLCAP_BIN_DIR and HULLCAP_TEST_TMP; run by hand, the defaults point into
the checkout), and a clean skip (exit 77, which CTest reports as skipped)
when an optional Debian module is missing."""
import importlib
import os
import sys

SRC = os.environ.get("HULLCAP_SOURCE_DIR",
                     os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
BIN = os.environ.get("HULLCAP_BIN_DIR", os.path.join(SRC, "build", "bin"))
TMP = os.environ.get("HULLCAP_TEST_TMP", "/tmp")
HULLCAP = os.path.join(BIN, "hullcap")
HULLCAPD = os.path.join(BIN, "hullcapd")


def require_modules(*names, package):
    """Imports the named modules, or exits 77 (skipped) naming the Debian
    package to install."""
    modules = []
    for name in names:
        try:
            modules.append(importlib.import_module(name))
        except ImportError as e:  # pragma: no cover
            print(f"SKIPPED: {package} not installed: {e}")
            sys.exit(77)
    return modules[0] if len(modules) == 1 else modules
