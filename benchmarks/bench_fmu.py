"""Benchmark of the PGK6_Plant FMU: fmpy call overhead, raw C doStep, and 10 s of plant vs scipy.

Run: ``/work/.venv/bin/python benchmarks/bench_fmu.py [--repeat 7]``

Prints three tables of medians (over ``--repeat`` runs) and ratios against a baseline measured in
the same run:

1. us per set-inputs (6 forces) + doStep (1 ms) + get-outputs (12 states + 12 actuator values)
   through fmpy's low-level ``fmi2SetReal`` / ``fmi2DoStep`` / ``fmi2GetReal`` with pre-built ctypes
   arrays, for 1..10 RK4 sub-steps; baseline: the same three calls straight on the ctypes
   functions of the binary (no fmpy status check). Target: <= 5 us with one sub-step.
2. raw C ``fmi2DoStep`` from a C driver against the bare CasADi forward-dynamics function
   ``mdl_f`` compiled alone; ratio doStep / (4 stages x n_substeps x mdl_f). Target: <= 1.5.
3. 10 s of the plant (cosine forces around the static hold forces, viscous friction 100 N s/m):
   the FMU (RK4, 1 ms, one sub-step, through fmpy) against scipy ``solve_ivp`` (RK45, rtol 1e-6)
   on the Python model ``robot.forward_dynamics``.
4. One FMU step as the master makes it (set 6 forces, doStep 1 ms, get every output): the
   master's ``FMUBlock.step`` (one native call, ``cosim.runtime.native``) against its baseline, a
   bare cffi call of the same native entry ``cosim_fmu_step`` from a Python loop; beside them the
   three fmpy/ctypes calls the block made before and the FMU's own work, the same calls in a C loop.
   The overhead of a row is its time minus the C loop's; target: ``FMUBlock.step`` within 1.5x of
   the bare cffi call (ratios of times paired within a repeat, then their median). Beside them, in
   the same rounds, one evaluation of the two naive Lagrange inverse dynamics of ``bench_pgk6.py``
   (SX, no CSE, the FMUs' portable flags, a C loop over 20000 states): the project's derivation
   (the stricter baseline of bench_pgk6's ratios) and the textbook ``M q_ddot + C + G`` form. They
   are the baselines of the target "the plant FMU's own set + doStep <= 1.2x one naive inverse
   dynamics"; the ratio is that of the same C loop without the get, over each, paired within a repeat.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from fmus.build import fmi_headers_dir
from fmus.models.pgk6 import POSE_SIGNALS, build_pgk6_fmus, plant_model
from fmus.codegen import c_compiler, compile_shared, generate_c

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_pgk6  # noqa: E402  (the naive Lagrange baseline, timed the same way as there)

POSE = [f"pose_{n}" for n in POSE_SIGNALS]
VEL = [f"vel_{n}" for n in POSE_SIGNALS]
QM = [f"Qm_{i}" for i in range(1, 7)]
OUT = POSE + VEL + [f"q_{i}" for i in range(1, 7)] + [f"q_dot_{i}" for i in range(1, 7)]
N_STATE_OUT = 12   # pose and velocity: the state outputs, read without evaluating g


def _table(title, header, rows):
    print(f"\n{title}")
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    line = "  ".join(f"{h:>{w}}" for h, w in zip(header, widths))
    print(line)
    print("-" * len(line))
    for r in rows:
        print("  ".join(f"{x:>{w}}" for x, w in zip(r, widths)))


class _Plant:
    """One initialized FMI 2 co-simulation instance with pre-built ctypes arrays."""

    def __init__(self, path, folder, md):
        self.md = md
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName="bench")
        self.fmu.instantiate()
        table = {v.name: v.valueReference for v in md.modelVariables}
        self.vr_in = (ctypes.c_uint * 6)(*[table[n] for n in QM])
        self.vr_out = (ctypes.c_uint * len(OUT))(*[table[n] for n in OUT])
        self.vr_nsub = (ctypes.c_uint * 1)(table["n_substeps"])
        self.vr_visc = (ctypes.c_uint * 6)(*[table[f"viscous_{i}"] for i in range(1, 7)])
        self.u = (ctypes.c_double * 6)()
        self.y = (ctypes.c_double * len(OUT))()
        start = {v.name: float(v.start) for v in md.modelVariables if v.start is not None}
        self.hold = np.array([start[n] for n in QM])  # the start values hold the robot at rest at home

    def init(self, n_substeps=1, viscous=0.0):
        f = self.fmu
        f.reset()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.fmi2SetInteger(f.component, self.vr_nsub, 1, (ctypes.c_int * 1)(n_substeps))
        f.fmi2SetReal(f.component, self.vr_visc, 6, (ctypes.c_double * 6)(*[viscous] * 6))
        f.exitInitializationMode()

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def bench_calls(plant, repeat, n_steps=2000):
    f = plant.fmu
    comp = f.component
    h = 1e-3
    set_w, step_w, get_w = f.fmi2SetReal, f.fmi2DoStep, f.fmi2GetReal
    set_r, step_r, get_r = f.dll.fmi2SetReal, f.dll.fmi2DoStep, f.dll.fmi2GetReal
    for fn in (set_r, get_r):
        fn.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t, ctypes.POINTER(ctypes.c_double)]
        fn.restype = ctypes.c_int
    step_r.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
    step_r.restype = ctypes.c_int
    for i, v in enumerate(plant.hold):
        plant.u[i] = v
    n_out = len(OUT)
    cases = [("set + doStep(H = 0) + get 12: call overhead (baseline)", 1, 0.0, N_STATE_OUT)] + [
        (f"set + doStep(1 ms) + get 12 (pose, vel), {n} RK4 sub-step{'s' if n > 1 else ''}", n, h, N_STATE_OUT)
        for n in (1, 2, 5, 10)] + [
        ("set + doStep(1 ms) + get 24 (+ q, q_dot: evaluates g), 1 RK4 sub-step", 1, h, n_out)]
    per = {c[0]: {"fmpy": [], "ctypes": []} for c in cases}
    for _ in range(repeat):                      # interleaved, so that load changes hit every case alike
        for label, n_sub, H, n_get in cases:
            for api, (s, d, g) in (("fmpy", (set_w, step_w, get_w)), ("ctypes", (set_r, step_r, get_r))):
                plant.init(n_sub)
                t0 = time.perf_counter()
                for k in range(n_steps):
                    s(comp, plant.vr_in, 6, plant.u)
                    d(comp, k * H, H, 1)
                    g(comp, plant.vr_out, n_get, plant.y)
                per[label][api].append((time.perf_counter() - t0) / n_steps * 1e6)
    med = {c: {api: statistics.median(v) for api, v in d.items()} for c, d in per.items()}
    base = med[cases[0][0]]["fmpy"]
    rows = []
    for label, n_sub, H, n_get in cases:
        m = med[label]
        target = "" if H == 0.0 or n_sub > 1 or n_get != N_STATE_OUT else ("yes" if m["fmpy"] <= 5.0 else "NO")
        rows.append([label, f"{m['fmpy']:.2f}", f"{m['ctypes']:.2f}", f"{m['fmpy'] - m['ctypes']:.2f}",
                     f"{m['fmpy'] / base:.2f}", target])
    _table("1. us per set(6 forces) + doStep + get through fmpy, median of %d x %d calls"
           % (repeat, n_steps),
           ["case", "fmpy us", "raw ctypes us", "fmpy wrapper us", "ratio vs baseline", "<= 5 us"], rows)


_DRIVER = textwrap.dedent(r"""
    #include <dlfcn.h>
    #include <stdio.h>
    #include <stdlib.h>
    #include <time.h>
    #include "fmi2Functions.h"
    typedef int (*casadi_fn)(const double **, double **, long long *, double *, int);
    typedef int (*casadi_work)(long long *, long long *, long long *, long long *);
    static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...)
    { (void)e; (void)n; (void)s; (void)c; fprintf(stderr, "%s\n", m); }
    static double now(void) { struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts); return ts.tv_sec + 1e-9 * ts.tv_nsec; }
    static int cmp(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y); }
    int main(int argc, char **argv) {
        void *fmu = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL), *bare = dlopen(argv[3], RTLD_NOW | RTLD_LOCAL);
        if (!fmu || !bare) { printf("dlopen failed: %s\n", dlerror()); return 2; }
        const char *guid = argv[2];
        unsigned vr_nsub = (unsigned)atoi(argv[4]), vr_qm0 = (unsigned)atoi(argv[5]);
        int repeat = atoi(argv[6]), n_steps = 2000;
        fmi2InstantiateTYPE *inst = (fmi2InstantiateTYPE *)dlsym(fmu, "fmi2Instantiate");
        fmi2SetupExperimentTYPE *setup = (fmi2SetupExperimentTYPE *)dlsym(fmu, "fmi2SetupExperiment");
        fmi2EnterInitializationModeTYPE *enter = (fmi2EnterInitializationModeTYPE *)dlsym(fmu, "fmi2EnterInitializationMode");
        fmi2ExitInitializationModeTYPE *exit_ = (fmi2ExitInitializationModeTYPE *)dlsym(fmu, "fmi2ExitInitializationMode");
        fmi2DoStepTYPE *step = (fmi2DoStepTYPE *)dlsym(fmu, "fmi2DoStep");
        fmi2SetIntegerTYPE *seti = (fmi2SetIntegerTYPE *)dlsym(fmu, "fmi2SetInteger");
        fmi2GetRealTYPE *getr = (fmi2GetRealTYPE *)dlsym(fmu, "fmi2GetReal");
        fmi2ResetTYPE *reset = (fmi2ResetTYPE *)dlsym(fmu, "fmi2Reset");
        fmi2FreeInstanceTYPE *freei = (fmi2FreeInstanceTYPE *)dlsym(fmu, "fmi2FreeInstance");
        casadi_fn f = (casadi_fn)dlsym(bare, "mdl_f");
        casadi_work fw = (casadi_work)dlsym(bare, "mdl_f_work");
        fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
        fmi2Component c = inst("bench", fmi2CoSimulation, guid, "", &cb, fmi2False, fmi2False);
        if (!c || !f || !fw) { printf("setup failed\n"); return 2; }
        long long na, nr, niw, nw;
        fw(&na, &nr, &niw, &nw);
        double *w = calloc((size_t)nw + 1, sizeof(double));
        long long *iw = calloc((size_t)niw + 1, sizeof(long long));
        const double *arg[64]; double *res[64];
        double x[12], u[6], p[13] = {0}, xdot[12], qm[6];
        unsigned vr_x[12];
        for (int j = 0; j < 12; j++) vr_x[j] = 1 + j;
        unsigned vr_u[6];
        for (int j = 0; j < 6; j++) vr_u[j] = vr_qm0 + j;
        double *samples = malloc(sizeof(double) * repeat);
        /* bare forward dynamics at the start state */
        setup(c, fmi2False, 0, 0, fmi2False, 0); enter(c); exit_(c);
        getr(c, vr_x, 12, x); getr(c, vr_u, 6, qm);
        for (int j = 0; j < 6; j++) u[j] = qm[j];
        unsigned vr_p[13];
        for (int j = 0; j < 13; j++) vr_p[j] = vr_qm0 + 6 + j;   /* the parameters follow the inputs */
        getr(c, vr_p, 13, p);
        arg[0] = x; arg[1] = u; arg[2] = p; res[0] = xdot;
        int subs[4] = {1, 2, 5, 10};
        double *ratio = malloc(sizeof(double) * repeat * 4), *tstep = malloc(sizeof(double) * repeat * 4);
        for (int r = 0; r < repeat; r++) {   /* paired: mdl_f and doStep timed back to back */
            double t0 = now();
            for (int k = 0; k < 20000; k++) f(arg, res, iw, w, 0);
            samples[r] = (now() - t0) / 20000;
            for (int s = 0; s < 4; s++) {
                reset(c); setup(c, fmi2False, 0, 0, fmi2False, 0); enter(c);
                seti(c, &vr_nsub, 1, &subs[s]); exit_(c);
                t0 = now();
                for (int k = 0; k < n_steps; k++) {
                    if (step(c, k * 1e-3, 1e-3, fmi2True) != fmi2OK) { printf("step failed\n"); return 3; }
                }
                tstep[s * repeat + r] = (now() - t0) / n_steps;
                ratio[s * repeat + r] = tstep[s * repeat + r] / (4.0 * subs[s] * samples[r]);
            }
        }
        qsort(samples, (size_t)repeat, sizeof(double), cmp);
        printf("f %.6e\n", samples[repeat / 2]);
        for (int s = 0; s < 4; s++) {
            qsort(tstep + s * repeat, (size_t)repeat, sizeof(double), cmp);
            qsort(ratio + s * repeat, (size_t)repeat, sizeof(double), cmp);
            printf("step %d %.6e %.6e\n", subs[s], tstep[s * repeat + repeat / 2], ratio[s * repeat + repeat / 2]);
        }
        freei(c);
        return 0;
    }
""")


def bench_raw_c(fmu_path, folder, md, repeat):
    model = plant_model()
    table = {v.name: v.valueReference for v in md.modelVariables}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        c_path = generate_c([model.c_functions()[0]], "bare", tmp)
        bare = compile_shared([c_path], tmp / "bare.so")          # the same -O2 as the FMU
        src = tmp / "driver.c"
        src.write_text(_DRIVER)
        exe = tmp / "driver"
        subprocess.run([c_compiler(), "-O2", "-Wall", "-Wextra", "-Wno-unused-parameter", f"-I{fmi_headers_dir()}",
                        str(src), "-o", str(exe), "-ldl"], check=True)
        lib = Path(folder) / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
        out = subprocess.run([str(exe), str(lib), md.guid, str(bare), str(table["n_substeps"]), str(table["Qm_1"]),
                              str(repeat)], capture_output=True, text=True, check=True).stdout
    t_f, steps = None, {}
    for ln in out.splitlines():
        parts = ln.split()
        if parts[0] == "f":
            t_f = float(parts[1])
        elif parts[0] == "step":
            steps[int(parts[1])] = (float(parts[2]), float(parts[3]))
    rows = [["bare mdl_f = [vel; forward dynamics] (baseline)", f"{t_f * 1e6:.3f}", "", "1.00", ""]]
    for n, (t, ratio) in steps.items():
        rows.append([f"fmi2DoStep, {n} RK4 sub-steps", f"{t * 1e6:.3f}", f"{4 * n * t_f * 1e6:.3f}", f"{ratio:.2f}",
                     "yes" if ratio <= 1.5 else "NO"])
    _table("2. raw C from a C driver (median of %d paired runs; ratio = doStep / (4 n mdl_f))" % repeat,
           ["case", "us", "4 n x mdl_f us", "ratio", "<= 1.5"], rows)


def bench_10s(plant, repeat):
    from scipy.integrate import solve_ivp

    from symbolic.pgk6 import Robot

    robot = Robot.default()
    hold = plant.hold
    viscous = np.full(6, 100.0)
    eps, omega = 0.01, 2 * np.pi

    def qm(t):
        return hold * (1.0 + eps * np.cos(omega * t))

    x0 = np.concatenate([robot.params.home_pose, np.zeros(6)])
    h, n = 1e-3, 10000
    f = plant.fmu
    comp = f.component
    t_fmu, t_scipy = [], []
    for _ in range(repeat):
        plant.init(1, viscous=100.0)
        t0 = time.perf_counter()
        for k in range(n):
            for i, v in enumerate(qm(k * h)):
                plant.u[i] = v
            f.fmi2SetReal(comp, plant.vr_in, 6, plant.u)
            f.fmi2DoStep(comp, k * h, h, 1)
            f.fmi2GetReal(comp, plant.vr_out, len(OUT), plant.y)
        t_fmu.append(time.perf_counter() - t0)
        x_fmu = np.array(plant.y[:12])
        t0 = time.perf_counter()
        sol = solve_ivp(lambda t, x: np.concatenate([x[6:], robot.forward_dynamics(x[:6], x[6:], qm(t),
                                                                                   viscous=viscous)]),
                        (0.0, n * h), x0, method="RK45", rtol=1e-6, atol=1e-9)
        t_scipy.append(time.perf_counter() - t0)
    x_sp = sol.y[:, -1]
    m_fmu, m_sp = statistics.median(t_fmu), statistics.median(t_scipy)
    _table("3. 10 s of plant (median of %d runs); final |pose FMU - pose scipy| = %.2e m"
           % (repeat, np.abs(x_fmu[:6] - x_sp[:6]).max()),
           ["case", "wall s", "ratio vs scipy"],
           [["scipy solve_ivp RK45 on robot.forward_dynamics (baseline)", f"{m_sp:.3f}", "1.00"],
            ["FMU via fmpy, RK4 1 ms, 1 sub-step (10000 x set+step+get)", f"{m_fmu:.3f}", f"{m_fmu / m_sp:.3f}"]])


_STEP_DRIVER = textwrap.dedent(r"""
    #include <dlfcn.h>
    #include <stdio.h>
    #include <stdlib.h>
    #include <string.h>
    #include <time.h>
    #include "fmi2Functions.h"
    static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...)
    { (void)e; (void)n; (void)s; (void)c; fprintf(stderr, "%s\n", m); }
    static double now(void) { struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts); return ts.tv_sec + 1e-9 * ts.tv_nsec; }
    static int parse(const char *text, unsigned *out) {
        int n = 0;
        char *s = strdup(text);
        for (char *tok = strtok(s, ","); tok; tok = strtok(NULL, ",")) out[n++] = (unsigned)atoi(tok);
        free(s);
        return n;
    }
    /* argv: library guid vr_in vr_out values_in n_steps -> prints seconds per set + doStep + get */
    int main(int argc, char **argv) {
        (void)argc;
        void *fmu = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
        if (!fmu) { printf("dlopen failed: %s\n", dlerror()); return 2; }
        unsigned vr_in[256], vr_out[256];
        int n_in = parse(argv[3], vr_in), n_out = parse(argv[4], vr_out), n_steps = atoi(argv[6]);
        double u[256], y[256];
        char *s = strdup(argv[5]);
        int i = 0;
        for (char *tok = strtok(s, ","); tok && i < n_in; tok = strtok(NULL, ",")) u[i++] = atof(tok);
        free(s);
        fmi2InstantiateTYPE *inst = (fmi2InstantiateTYPE *)dlsym(fmu, "fmi2Instantiate");
        fmi2SetupExperimentTYPE *setup = (fmi2SetupExperimentTYPE *)dlsym(fmu, "fmi2SetupExperiment");
        fmi2EnterInitializationModeTYPE *enter = (fmi2EnterInitializationModeTYPE *)dlsym(fmu, "fmi2EnterInitializationMode");
        fmi2ExitInitializationModeTYPE *exit_ = (fmi2ExitInitializationModeTYPE *)dlsym(fmu, "fmi2ExitInitializationMode");
        fmi2DoStepTYPE *step = (fmi2DoStepTYPE *)dlsym(fmu, "fmi2DoStep");
        fmi2SetRealTYPE *setr = (fmi2SetRealTYPE *)dlsym(fmu, "fmi2SetReal");
        fmi2GetRealTYPE *getr = (fmi2GetRealTYPE *)dlsym(fmu, "fmi2GetReal");
        fmi2FreeInstanceTYPE *freei = (fmi2FreeInstanceTYPE *)dlsym(fmu, "fmi2FreeInstance");
        fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
        fmi2Component c = inst("bench", fmi2CoSimulation, argv[2], "", &cb, fmi2False, fmi2False);
        if (!c) { printf("instantiate failed\n"); return 2; }
        setup(c, fmi2False, 0, 0, fmi2False, 0); enter(c); exit_(c);
        double t0 = now();
        for (int k = 0; k < n_steps; k++) {
            if (setr(c, vr_in, (size_t)n_in, u) > fmi2Warning || step(c, k * 1e-3, 1e-3, fmi2True) > fmi2Warning ||
                getr(c, vr_out, (size_t)n_out, y) > fmi2Warning) { printf("step failed\n"); return 3; }
        }
        printf("%.9e\n", (now() - t0) / n_steps);
        freei(c);
        return 0;
    }
""")


_SET_STEP = "C loop: fmi2SetReal + fmi2DoStep, no get"
_NAIVE = "naive Lagrange (the project's derivation, no CSE): bench_pgk6's baseline"
_TEXTBOOK = "textbook Lagrange M(q) q_ddot + C + G (no CSE)"


def bench_native_step(path, md, repeat, n_steps=2000):
    from cosim.experiments.pgk6.wiring import pgk6_ports
    from cosim.runtime import native
    from cosim.runtime.blocks import FMUBlock

    h = 1e-3
    blk = FMUBlock(path, "plant", ports=pgk6_ports("plant"))
    hold = np.array([float(v.start) for v in md.modelVariables if v.name in QM])  # at rest at home
    vr_in = [v.valueReference for v in md.modelVariables if v.causality == "input"]
    vr_out = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    assert len(vr_in) == blk.n_u and len(vr_out) == blk.n_y  # the block's own calls: every port is Real
    from symbolic.pgk6 import Robot

    robot = Robot.default()
    # bench_pgk6's two naive builds (their libraries shared with it) on its states
    pose, vel, acc = bench_pgk6._states(robot, 20000, seed=1)
    prm = (np.array([robot.params.payload_mass]), np.zeros(6), np.full(6, 0.7))
    naive_id, textbook_id = (
        bench_pgk6.c_loop(label, fns, "portable").bind("inverse_dynamics", (pose, vel, acc, *prm))
        for label, fns in ((bench_pgk6._BASELINE, bench_pgk6.lagrange_functions(robot.params, cse=False)),
                           (bench_pgk6._TEXTBOOK, bench_pgk6.textbook_lagrange(robot.params))))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "driver.c").write_text(_STEP_DRIVER)
        exe = tmp / "driver"
        subprocess.run([c_compiler(), "-O2", "-Wall", f"-I{fmi_headers_dir()}", str(tmp / "driver.c"), "-o", str(exe),
                        "-ldl"], check=True)
        folder = extract(str(path), unzipdir=tmp / "fmu")
        lib = Path(folder) / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"

        def c_loop(outputs):
            out = subprocess.run([str(exe), str(lib), md.guid, ",".join(map(str, vr_in)), ",".join(map(str, outputs)),
                                  ",".join(repr(float(v)) for v in hold), str(n_steps)],
                                 capture_output=True, text=True, check=True).stdout
            return float(out.split()[0])

        def python_loop(kind):
            blk.setup(0.0, h, n_steps)
            blk.u[:] = hold
            try:
                if kind == "cffi":
                    f, ctx = native.library()[1].cosim_fmu_step, blk._n
                    t0 = time.perf_counter()
                    for k in range(n_steps):
                        f(ctx, k * h, h)
                elif kind == "block":
                    step = blk.step
                    t0 = time.perf_counter()
                    for k in range(n_steps):
                        step(k * h, h)
                else:  # the block's previous path: three ctypes calls on pre-built arrays, statuses checked
                    fn, c = blk._fmu._functions, blk._c
                    s_, d_, g_ = fn["fmi2SetReal"], fn["fmi2DoStep"], fn["fmi2GetReal"]
                    vi, vo = (ctypes.c_uint * len(vr_in))(*vr_in), (ctypes.c_uint * len(vr_out))(*vr_out)
                    u = (ctypes.c_double * len(vr_in))(*hold)
                    y = (ctypes.c_double * len(vr_out))()
                    t0 = time.perf_counter()
                    for k in range(n_steps):
                        if s_(c, vi, len(vr_in), u) > 1 or d_(c, k * h, h, 1) > 1 or g_(c, vo, len(vr_out), y) > 1:
                            raise RuntimeError("a call failed")
                return (time.perf_counter() - t0) / n_steps
            finally:
                blk.close()

        cases = {"C loop: fmi2SetReal + fmi2DoStep + fmi2GetReal, no Python (the FMU's own work)":
                 lambda: c_loop(vr_out),
                 "bare cffi call of the native entry cosim_fmu_step (baseline)": lambda: python_loop("cffi"),
                 "FMUBlock.step, the master's FMU block (one native call)": lambda: python_loop("block"),
                 "three ctypes calls set + doStep + get (the block's calls before)": lambda: python_loop("ctypes"),
                 _SET_STEP: lambda: c_loop([]), _NAIVE: naive_id, _TEXTBOOK: textbook_id}
        times = {label: [] for label in cases}
        for _ in range(repeat):  # interleaved, so that load changes hit every case alike
            for label, run in cases.items():
                times[label].append(run() * 1e6)
    naive_us, textbook_us, set_step = times.pop(_NAIVE), times.pop(_TEXTBOOK), times.pop(_SET_STEP)
    labels = list(times)
    floor, base = times[labels[0]], times[labels[1]]
    rows = []
    for label in labels:
        v = times[label]
        # ratios paired within a repeat (the cases of one repeat ran back to back), then their median
        ratio = statistics.median(x / b for x, b in zip(v, base))
        over = statistics.median(x - f for x, f in zip(v, floor))
        first = label == labels[0]
        rows.append([label, f"{statistics.median(v):.2f}", "" if first else f"{over:.2f}", f"{ratio:.2f}",
                     ("yes" if ratio <= 1.5 else "NO") if label == labels[2] else ""])
    # (a ratio of overheads is not shown: the C loop runs in another process, and the difference of two
    # noisy times of the same size as the cffi call's own cost is mostly noise on a shared machine)
    _table(f"4. us per FMU step as the master makes it (set {len(vr_in)} + doStep 1 ms + get {len(vr_out)}), median "
           f"of {repeat} x {n_steps} steps; ratios and overheads paired within a repeat",
           ["case", "us", "overhead us (over the C loop)", "vs cffi call", "<= 1.5x"], rows)
    rows = []
    for label, base_us in ((_NAIVE, naive_us), (_TEXTBOOK, textbook_us)):
        ratio = statistics.median(f / n for f, n in zip(set_step, base_us))
        rows.append([label, f"{statistics.median(base_us):.3f}", f"{statistics.median(set_step):.3f}",
                     f"{ratio:.2f}", "yes" if ratio <= 1.2 else "NO"])
    _table("5. the plant FMU's own set 6 + doStep (1 ms, 1 RK4 sub-step; a C loop as in table 4, no get) against one "
           "naive inverse dynamics (bench_pgk6's two no-CSE Lagrange builds, portable flags), the same rounds; "
           "ratio paired within a repeat", ["baseline", "baseline us", "FMU set + doStep us", "FMU / baseline",
                                            "<= 1.2x"], rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="runs per case (median)")
    args = parser.parse_args(argv)
    path = build_pgk6_fmus(fmi_versions=(2,))["PGK6_Plant_fmi2"]
    md = read_model_description(str(path))
    with tempfile.TemporaryDirectory() as tmp:
        folder = extract(str(path), unzipdir=tmp)
        print(f"PGK6_Plant FMI 2.0 ({path}), python {sys.version.split()[0]}, {os.cpu_count()} CPUs")
        plant = _Plant(path, folder, md)
        try:
            bench_calls(plant, args.repeat)
            bench_raw_c(path, folder, md, args.repeat)
            bench_10s(plant, max(1, args.repeat // 3))
        finally:
            plant.close()
    bench_native_step(path, md, args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
