"""Settings shared by every test.

The test suite starts many role processes on a 2-core machine, several at once, next to
whatever else the machine runs.  A live role starved of CPU for a few seconds can then miss its
liveliness lease and be declared dead.  That has nothing to do with what the tests check, but
it would make them flaky.  The suite therefore gives every session a 7 s lease (the product
default is 5 s), unless the caller set ``AGENTCOMM_LEASE_MS`` already.  Tests that measure how
fast a dead or frozen role is noticed read the effective lease from
``agentcomm.transport.session.lease_ms()``.  The lease must stay below the 10 s step timeout those
tests give the environment, so that a frozen role is named before anything else times out.
"""

import os

os.environ.setdefault("AGENTCOMM_LEASE_MS", "7000")

# Test-only code (the fuzzer, process helpers) lives in tests/support, importable by name.
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent / "support"))

import tempfile  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="session")
def _temporary_files_under_pytest(tmp_path_factory: pytest.TempPathFactory):
    """The suite's temporary files (and its role processes', through ``TMPDIR``) go under
    pytest's own temporary tree, which pytest prunes to the last few sessions.  Tests that
    make `up` fail on purpose leave what a user would want left: the run's kept role logs
    (``agentcomm-<run>-*``, named in the error message); in /tmp they would pile up."""
    d = str(tmp_path_factory.mktemp("tmp"))
    before_env, before_dir = os.environ.get("TMPDIR"), tempfile.tempdir
    os.environ["TMPDIR"], tempfile.tempdir = d, d
    yield
    tempfile.tempdir = before_dir
    if before_env is None:
        os.environ.pop("TMPDIR", None)
    else:
        os.environ["TMPDIR"] = before_env
