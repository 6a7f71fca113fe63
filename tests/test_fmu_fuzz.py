"""A standing, seeded FMI call-sequence fuzz of every FMU kind the toolkit builds, for FMI 2 and 3, CS and ME.

The driver (``tests/fuzz/fmu_fuzz.c``, helpers in ``tests/_fuzz.py``) is linked with each FMU's shipped
sources, under ASan + UBSan where the compiler has them, and runs out of process: a crash or a hang fails
the test instead of killing pytest. Pass criterion: no crash, no hang, no sanitizer finding, every status
at most Error and every non-OK status with a log line. ``PGK_COSIM_FUZZ_SEQUENCES=3000`` runs the long
version (the issue's "done when").
"""

from __future__ import annotations

import functools
import os
import zipfile

import pytest

from _fuzz import fmu_kinds, fuzz_binary, run_fuzz, sanitizers

SEQUENCES = int(os.environ.get("PGK_COSIM_FUZZ_SEQUENCES", "200"))
KINDS = ["PGK6_Plant", "PGK6_InverseDynamics", "PAM2_Plant", "NARX_test", "Pendulum", "Filter2", "BouncingBall"]


@functools.lru_cache(maxsize=None)
def _kinds():
    return fmu_kinds()


def _sources(path):
    with zipfile.ZipFile(path) as zf:
        # the C of the model and the glue (FMI 3 also ships sources/buildDescription.xml, a listing of it)
        return {n: zf.read(n) for n in zf.namelist() if n.startswith("sources/") and n.endswith((".c", ".h"))}


def test_the_fuzz_build_has_the_sanitizers():
    ok, why = sanitizers()
    if not ok:
        pytest.skip(f"the fuzz runs without AddressSanitizer/UBSan: {why}")


def test_every_fmu_kind_the_toolkit_builds_is_fuzzed():
    assert sorted(_kinds()) == sorted(KINDS)


@pytest.mark.parametrize("name", KINDS)
def test_random_call_sequences_never_crash_hang_or_misreport(name):
    fmi2, fmi3 = _kinds()[name]
    assert _sources(fmi2) == _sources(fmi3)      # one driver covers the C of both FMUs (2 and 3, CS and ME)
    run = run_fuzz(fuzz_binary(fmi2), SEQUENCES)
    detail = "\n".join([run.summary(), *run.failures[:20], run.stderr[-4000:]])
    assert run.passed, detail
    assert (run.crashes, run.hangs, run.sanitizer, run.violations) == (0, 0, 0, 0), detail
    calls = run.stats["calls"]
    assert calls > 20 * SEQUENCES                # the sequences are not cut short
    assert run.stats["ok"] > 0.3 * calls and run.stats["error"] > 0.1 * calls, detail   # both paths exercised
    assert run.stats["steps"] > SEQUENCES, detail


@pytest.mark.parametrize("fault, counter", [("crash", "crashes"), ("hang", "hangs"), ("violation", "violations"),
                                            ("overflow", "sanitizer")])
def test_the_harness_catches_each_kind_of_failure(fault, counter):
    if fault == "overflow" and not sanitizers()[0]:
        counter = "crashes"                      # without ASan the overflow is followed by a SIGSEGV
    run = run_fuzz(fuzz_binary(_kinds()["Pendulum"][0]), 3, timeout=2, extra=("--self-test", fault))
    assert getattr(run, counter) == 1 and run.ok == 2, run.summary()
    assert run.failures and run.failures[0].startswith("FAIL seq=0")
