"""Out-of-process blocks: an FMU that crashes or hangs stops the run with a named error, the master lives on."""

import numpy as np
import pytest

from cosim.runtime.blocks import FMUBlock, IsolatedBlock, PythonBlock
from cosim.runtime.system import CosimError, System

from _isolated_helpers import Faulty
from test_master_fmu import ACCURATE, first_order


def source():
    return PythonBlock("src", outfcn=lambda t, x, u, p: [t], outputs=["y"], feedthrough=False)


@pytest.mark.parametrize("how, cause", [("segfault", "the process died (signal SIGSEGV)"),
                                        ("hang", "no answer within 3 s (the FMU hangs)")])
def test_a_crash_or_a_hang_is_a_named_error_and_the_master_survives(how, cause):
    blk = IsolatedBlock(Faulty, "faulty", how=how, t_fail=0.25, timeout=3.0)
    with pytest.raises(CosimError) as e:
        System([source(), blk], [("src.y", "faulty.u")]).run(t_end=1.0, h=0.1)
    err = e.value
    assert err.block == "faulty" and cause in str(err) and "during step" in str(err)
    assert err.time == pytest.approx(0.3) and len(err.results) == 4  # t = 0 .. 0.3 recorded
    # n_{k+1} = n_k + 1 + t_{k+1} (Gauss-Seidel: the source's output at the step's end)
    np.testing.assert_allclose(err.results["faulty.n"], [0.0, 1.1, 2.3, 3.6], rtol=1e-12)
    assert blk._proc is None  # the child is gone


def test_an_error_in_the_child_is_reported_with_its_message():
    blk = IsolatedBlock(Faulty, "faulty", how="raise", t_fail=0.1, timeout=5.0)
    with pytest.raises(CosimError, match="the model rejected u"):
        System([source(), blk], [("src.y", "faulty.u")]).run(t_end=1.0, h=0.1)


def test_an_isolated_fmu_gives_the_same_results_as_in_process():
    from fmus.build import build_fmu

    path = build_fmu(first_order(), 3, golden=False)
    params = dict(ACCURATE, a=-1.0, b=2.0)
    ours = System([source(), FMUBlock(path, "A", parameters=params)], [("src.y", "A.u")]).run(t_end=0.5, h=0.05)
    iso = IsolatedBlock(FMUBlock, path, "A", parameters=params, timeout=10.0)
    assert iso.feedthrough == {"y": frozenset()} and iso.input_port("u").unit == "m"
    res = System([source(), iso], [("src.y", "A.u")]).run(t_end=0.5, h=0.05, discard_retries=2)
    np.testing.assert_array_equal(res.data, ours.data)
