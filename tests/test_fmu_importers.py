"""The FMUs in independent importers (libcosim for FMI 2, Ecos for FMI 2 and 3, each run in a subprocess)
and under valgrind memcheck."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from _fmu_helpers import built, description, get_real, init, instance, set_real, unzipped, vrs
from fmus.codegen import c_compiler

HERE = Path(__file__).parent


def _libcosim(spec: dict, tmp_path, runner: str = "_libcosim_run.py") -> np.ndarray:
    """Run an importer script in a subprocess: a crash in the importer fails this test only."""
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(json.dumps(spec))
    proc = subprocess.run([sys.executable, str(HERE / runner), str(spec_file)], capture_output=True,
                          text=True, timeout=300)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, f"{runner} failed (rc {proc.returncode}):\n{proc.stdout[-3000:]}\n" \
                                           f"{proc.stderr[-3000:]}"
    result = json.loads(lines[-1][len("RESULT "):])
    assert "error" not in result, result
    return np.array(result["rows"])


def _golden(name):
    path = built(name, 2)
    with open(path.with_name(path.stem + "_ref.csv")) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


@pytest.mark.parametrize("name", ["Pendulum", "PGK6_Plant"])
def test_libcosim_reproduces_the_golden_run(name, tmp_path):
    cols, rows = _golden(name)
    md = description(built(name, 2))
    step = float(rows[1, 0] - rows[0, 0])
    got = _libcosim({"fmu": str(built(name, 2)), "step": step, "steps": rows.shape[0] - 1,
                     "outputs": vrs(md, cols[1:])}, tmp_path)
    np.testing.assert_allclose(got[:, 0], rows[1:, 0], rtol=1e-12)
    for k, col in enumerate(cols[1:], start=1):
        np.testing.assert_allclose(got[:, k], rows[1:, k], rtol=1e-6, atol=1e-9, err_msg=col)


def test_libcosim_and_fmpy_agree_on_the_inverse_dynamics(tmp_path):
    from symbolic.pgk6 import Robot
    from symbolic.pgk6.trajectories import paper_trajectories

    tr = paper_trajectories(Robot.default())[3]
    path = built("PGK6_InverseDynamics", 2)
    md = description(path)
    names = [f"{g}_{n}" for g in ("pose", "vel", "acc") for n in ("X", "Y", "Z", "psi", "phi", "theta")]
    in_vr, out_vr = vrs(md, names), vrs(md, [f"Qm_{i}" for i in range(1, 7)])
    idx = np.arange(0, tr.t.size, 100)
    samples = [np.concatenate([tr.pose[k], tr.vel[k], tr.acc[k]]) for k in idx]
    inputs = [{str(v): float(x) for v, x in zip(in_vr, s)} for s in samples]
    got = _libcosim({"fmu": str(path), "step": 0.01, "steps": len(idx), "inputs": inputs, "outputs": out_vr},
                    tmp_path)[:, 1:]
    with instance(path) as (fmu, md, _):
        init(fmu, md)
        ref = []
        for s in samples:
            set_real(fmu, md, in_vr, s)
            ref.append(get_real(fmu, md, out_vr))
    np.testing.assert_allclose(got, np.array(ref), rtol=1e-12, atol=1e-12)
    expected = Robot.default().inverse_dynamics(tr.pose[idx], tr.vel[idx], tr.acc[idx])
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


def _ecos(spec: dict, tmp_path) -> np.ndarray:
    return _libcosim(spec, tmp_path, runner="_ecos_run.py")


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", ["Pendulum", "PGK6_Plant"])
def test_ecos_reproduces_the_golden_run(name, version, tmp_path):
    cols, rows = _golden(name)
    step = float(rows[1, 0] - rows[0, 0])
    got = _ecos({"fmu": str(built(name, version)), "step": step, "steps": rows.shape[0] - 1,
                 "outputs": cols[1:]}, tmp_path)
    np.testing.assert_allclose(got[:, 0], rows[1:, 0], rtol=1e-9)
    for k, col in enumerate(cols[1:], start=1):
        np.testing.assert_allclose(got[:, k], rows[1:, k], rtol=1e-6, atol=1e-9, err_msg=col)


@pytest.mark.parametrize("version", [2, 3])
def test_ecos_inverse_dynamics_matches_the_robot(version, tmp_path):
    from symbolic.pgk6 import Robot
    from symbolic.pgk6.trajectories import paper_trajectories

    robot = Robot.default()
    tr = paper_trajectories(robot)[4]
    idx = np.arange(0, tr.t.size, 100)
    names = [f"{g}_{n}" for g in ("pose", "vel", "acc") for n in ("X", "Y", "Z", "psi", "phi", "theta")]
    inputs = [dict(zip(names, map(float, np.concatenate([tr.pose[k], tr.vel[k], tr.acc[k]])))) for k in idx]
    got = _ecos({"fmu": str(built("PGK6_InverseDynamics", version)), "step": 0.01, "steps": len(idx),
                 "inputs": inputs, "outputs": [f"Qm_{i}" for i in range(1, 7)]}, tmp_path)[:, 1:]
    expected = robot.inverse_dynamics(tr.pose[idx], tr.vel[idx], tr.acc[idx])
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


_DRIVER = textwrap.dedent(r"""
    /* A minimal FMI 2.0 co-simulation master for memcheck runs of one FMU binary. */
    #include <dlfcn.h>
    #include <stdarg.h>
    #include <stdio.h>
    #include <stdlib.h>
    #include <string.h>
    #include "fmi2Functions.h"

    static int n_messages = 0;
    static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                       fmi2String message, ...) {
        (void)env; (void)name; (void)status; (void)category; (void)message;
        n_messages++;
    }

    #define LOAD(T, NAME) T *NAME = (T *)dlsym(lib, #NAME); if (!NAME) { printf("missing %s\n", #NAME); return 2; }

    int main(int argc, char **argv) {
        if (argc < 5) return 2;
        void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
        if (!lib) { printf("dlopen: %s\n", dlerror()); return 2; }
        const char *guid = argv[2];
        unsigned int vr_in = (unsigned int)atoi(argv[3]), vr_out = (unsigned int)atoi(argv[4]);
        LOAD(fmi2InstantiateTYPE, fmi2Instantiate) LOAD(fmi2SetupExperimentTYPE, fmi2SetupExperiment)
        LOAD(fmi2EnterInitializationModeTYPE, fmi2EnterInitializationMode)
        LOAD(fmi2ExitInitializationModeTYPE, fmi2ExitInitializationMode) LOAD(fmi2DoStepTYPE, fmi2DoStep)
        LOAD(fmi2SetRealTYPE, fmi2SetReal) LOAD(fmi2GetRealTYPE, fmi2GetReal) LOAD(fmi2ResetTYPE, fmi2Reset)
        LOAD(fmi2GetFMUstateTYPE, fmi2GetFMUstate) LOAD(fmi2SetFMUstateTYPE, fmi2SetFMUstate)
        LOAD(fmi2FreeFMUstateTYPE, fmi2FreeFMUstate) LOAD(fmi2SerializedFMUstateSizeTYPE, fmi2SerializedFMUstateSize)
        LOAD(fmi2SerializeFMUstateTYPE, fmi2SerializeFMUstate) LOAD(fmi2DeSerializeFMUstateTYPE, fmi2DeSerializeFMUstate)
        LOAD(fmi2TerminateTYPE, fmi2Terminate) LOAD(fmi2FreeInstanceTYPE, fmi2FreeInstance)
        fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
        fmi2Component c = fmi2Instantiate("memcheck", fmi2CoSimulation, guid, "", &cb, fmi2False, fmi2True);
        if (!c) { printf("instantiate failed\n"); return 2; }
        int bad = 0;
        for (int round = 0; round < 2; round++) {
            bad |= fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK;
            bad |= fmi2EnterInitializationMode(c) != fmi2OK;
            bad |= fmi2ExitInitializationMode(c) != fmi2OK;
            fmi2FMUstate s = NULL;
            double y = 0.0, u = 0.0;
            bad |= fmi2GetReal(c, &vr_in, 1, &u) != fmi2OK;
            for (int k = 0; k < 20; k++) {
                if (k == 5) bad |= fmi2GetFMUstate(c, &s) != fmi2OK;
                bad |= fmi2DoStep(c, k * 1e-3, 1e-3, fmi2True) != fmi2OK;
                bad |= fmi2GetReal(c, &vr_out, 1, &y) != fmi2OK;
            }
            bad |= fmi2SetFMUstate(c, s) != fmi2OK;
            size_t n = 0;
            bad |= fmi2SerializedFMUstateSize(c, s, &n) != fmi2OK;
            fmi2Byte *bytes = malloc(n);
            fmi2FMUstate s2 = NULL;
            bad |= fmi2SerializeFMUstate(c, s, bytes, n) != fmi2OK;
            bad |= fmi2DeSerializeFMUstate(c, bytes, n, &s2) != fmi2OK;
            bad |= fmi2SetFMUstate(c, s2) != fmi2OK;
            free(bytes);
            fmi2FreeFMUstate(c, &s);
            fmi2FreeFMUstate(c, &s2);
            fmi2FMUstate kept = NULL;                                /* never freed by this master: */
            bad |= fmi2GetFMUstate(c, &kept) != fmi2OK;              /* FreeInstance must release it */
            double nan = 0.0 / 0.0;
            bad |= fmi2SetReal(c, &vr_in, 1, &nan) != fmi2Error;     /* must be refused and logged */
            bad |= fmi2DoStep(c, 0.0, 1e-3, fmi2True) != fmi2Error;  /* Error state */
            bad |= fmi2Reset(c) != fmi2OK;
            (void)u;
        }
        bad |= fmi2Terminate(c) != fmi2Error;   /* Instantiated after reset: Terminate is the wrong state */
        fmi2FreeInstance(c);
        dlclose(lib);
        printf("ok=%d messages=%d\n", !bad, n_messages);
        return bad ? 1 : 0;
    }
""")


_DRIVER3 = textwrap.dedent(r"""
    /* A minimal FMI 3.0 co-simulation master for memcheck runs of one FMU binary. */
    #include <dlfcn.h>
    #include <stdio.h>
    #include <stdlib.h>
    #include "fmi3Functions.h"

    static int n_messages = 0;
    static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
        (void)env; (void)status; (void)category; (void)message;
        n_messages++;
    }

    #define LOAD(T, NAME) T *NAME = (T *)dlsym(lib, #NAME); if (!NAME) { printf("missing %s\n", #NAME); return 2; }

    int main(int argc, char **argv) {
        if (argc < 5) return 2;
        void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
        if (!lib) { printf("dlopen: %s\n", dlerror()); return 2; }
        const char *token = argv[2];
        fmi3ValueReference vr_in = (fmi3ValueReference)atoi(argv[3]), vr_out = (fmi3ValueReference)atoi(argv[4]);
        LOAD(fmi3InstantiateCoSimulationTYPE, fmi3InstantiateCoSimulation)
        LOAD(fmi3EnterInitializationModeTYPE, fmi3EnterInitializationMode)
        LOAD(fmi3ExitInitializationModeTYPE, fmi3ExitInitializationMode) LOAD(fmi3DoStepTYPE, fmi3DoStep)
        LOAD(fmi3SetFloat64TYPE, fmi3SetFloat64) LOAD(fmi3GetFloat64TYPE, fmi3GetFloat64) LOAD(fmi3ResetTYPE, fmi3Reset)
        LOAD(fmi3GetFMUStateTYPE, fmi3GetFMUState) LOAD(fmi3SetFMUStateTYPE, fmi3SetFMUState)
        LOAD(fmi3FreeFMUStateTYPE, fmi3FreeFMUState) LOAD(fmi3SerializedFMUStateSizeTYPE, fmi3SerializedFMUStateSize)
        LOAD(fmi3SerializeFMUStateTYPE, fmi3SerializeFMUState) LOAD(fmi3DeserializeFMUStateTYPE, fmi3DeserializeFMUState)
        LOAD(fmi3TerminateTYPE, fmi3Terminate) LOAD(fmi3FreeInstanceTYPE, fmi3FreeInstance)
        fmi3Instance c = fmi3InstantiateCoSimulation("memcheck", token, "", fmi3False, fmi3True, fmi3False, fmi3False,
                                                     NULL, 0, NULL, logger, NULL);
        if (!c) { printf("instantiate failed\n"); return 2; }
        int bad = 0;
        for (int round = 0; round < 2; round++) {
            bad |= fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0) != fmi3OK;
            bad |= fmi3ExitInitializationMode(c) != fmi3OK;
            fmi3FMUState s = NULL, s2 = NULL;
            double y = 0.0, t_ok = 0.0;
            fmi3Boolean ev, term, early;
            for (int k = 0; k < 20; k++) {
                if (k == 5) bad |= fmi3GetFMUState(c, &s) != fmi3OK;
                bad |= fmi3DoStep(c, k * 1e-3, 1e-3, fmi3True, &ev, &term, &early, &t_ok) != fmi3OK;
                bad |= fmi3GetFloat64(c, &vr_out, 1, &y, 1) != fmi3OK;
            }
            size_t n = 0;
            bad |= fmi3SerializedFMUStateSize(c, s, &n) != fmi3OK;
            fmi3Byte *bytes = malloc(n);
            bad |= fmi3SerializeFMUState(c, s, bytes, n) != fmi3OK;
            bad |= fmi3DeserializeFMUState(c, bytes, n, &s2) != fmi3OK;
            bad |= fmi3SetFMUState(c, s2) != fmi3OK;
            free(bytes);
            fmi3FreeFMUState(c, &s);
            fmi3FreeFMUState(c, &s2);
            fmi3FMUState kept = NULL;                                /* never freed by this master: */
            bad |= fmi3GetFMUState(c, &kept) != fmi3OK;              /* FreeInstance must release it */
            double nan = 0.0 / 0.0;
            bad |= fmi3SetFloat64(c, &vr_in, 1, &nan, 1) != fmi3Error;
            bad |= fmi3DoStep(c, 0.0, 1e-3, fmi3True, &ev, &term, &early, &t_ok) != fmi3Error;
            bad |= fmi3Reset(c) != fmi3OK;
        }
        bad |= fmi3Terminate(c) != fmi3Error;
        fmi3FreeInstance(c);
        dlclose(lib);
        printf("ok=%d messages=%d\n", !bad, n_messages);
        return bad ? 1 : 0;
    }
""")


@pytest.fixture(scope="module")
def memcheck_drivers(tmp_path_factory):
    from fmus.build import fmi_headers_dir

    folder = tmp_path_factory.mktemp("driver")
    exes = {}
    for version, text in ((2, _DRIVER), (3, _DRIVER3)):
        src = folder / f"driver{version}.c"
        src.write_text(text)
        exe = folder / f"driver{version}"
        subprocess.run([c_compiler(), "-O1", "-g", "-Wall", "-Wextra", "-Werror", "-Wno-unused-parameter",
                        f"-I{fmi_headers_dir()}", str(src), "-o", str(exe), "-ldl"], check=True, capture_output=True)
        exes[version] = exe
    return exes


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name, vr_in, vr_out", [("Pendulum", "torque", "energy"), ("PGK6_Plant", "Qm_1", "q_1")])
def test_shared_library_has_no_memory_errors_under_valgrind(memcheck_drivers, name, vr_in, vr_out, version):
    valgrind = shutil.which("valgrind")
    assert valgrind is not None, "valgrind is required for this test (apt-get install valgrind)"
    path = built(name, version)
    md = description(path)
    lib = Path(unzipped(path)) / "binaries" / ("linux64" if version == 2 else "x86_64-linux") / \
        f"{md.coSimulation.modelIdentifier}.so"
    cmd = [valgrind, "--error-exitcode=99", "--leak-check=full", "--errors-for-leak-kinds=definite",
           "--track-origins=yes", str(memcheck_drivers[version]), str(lib), md.guid, str(vrs(md, [vr_in])[0]),
           str(vrs(md, [vr_out])[0])]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-4000:]
    assert "ok=1" in proc.stdout
    assert "ERROR SUMMARY: 0 errors" in proc.stderr
    assert "definitely lost: 0 bytes" in proc.stderr or "All heap blocks were freed" in proc.stderr
