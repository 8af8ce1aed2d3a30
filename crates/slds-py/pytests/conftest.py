import os
import pathlib
import shutil

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[3]
FIXTURES = ROOT / "fixtures" / "cli"


@pytest.fixture
def fixtures():
    return FIXTURES


@pytest.fixture
def cli():
    """Path of the `slds` binary (SLDS_CLI, else target/debug/slds, else PATH)."""
    p = os.environ.get("SLDS_CLI")
    if p and os.path.exists(p):
        return p
    p = ROOT / "target" / "debug" / "slds"
    if p.exists():
        return str(p)
    found = shutil.which("slds")
    if found:
        return found
    if os.environ.get("CI") == "true":
        pytest.fail("the slds binary is missing (cargo build -p slds-cli); required under CI=true")
    pytest.skip("the slds binary is not built (cargo build -p slds-cli)")
