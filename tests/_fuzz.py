"""The FMI call-sequence fuzzer of ``tests/fuzz/fmu_fuzz.c``: built against an FMU's shipped sources, run out of process.

The driver is linked statically with the C an FMU ships in ``sources/`` (the same files its binary is
compiled from), with ``-fsanitize=address,undefined`` where the compiler can, and cached by content
hash beside the FMU build cache. Each sequence runs in a forked child of the driver, and the driver in
a subprocess of pytest, so that neither a crash nor a hang of the FMU takes the test run down.

Run the long version (3000 sequences per FMU kind) with::

    PGK_COSIM_FUZZ_SEQUENCES=3000 .venv/bin/python -m pytest tests/test_fmu_fuzz.py -v

or directly: ``python tests/_fuzz.py --sequences 3000`` prints one summary line per FMU kind.
"""

from __future__ import annotations

import functools
import os
import re
import subprocess
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

DRIVER = Path(__file__).parent / "fuzz" / "fmu_fuzz.c"
# float-cast-overflow is not part of GCC's -fsanitize=undefined (it is of clang's): a double too large for the
# integer it is cast to (a sample count of a huge step) is undefined behaviour the fuzz must see
SANITIZE = ("-fsanitize=address,undefined,float-cast-overflow", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer")
_UNITS = ("model_unit.c", "fmi2_glue.c", "fmi3_glue.c")
_ENV = {"ASAN_OPTIONS": "exitcode=86:detect_leaks=1:allocator_may_return_null=1:abort_on_error=0:"
                        "handle_segv=0:handle_sigbus=0:handle_sigfpe=0:handle_abort=0",  # a crash stays a signal
        "UBSAN_OPTIONS": "exitcode=87:halt_on_error=1:print_stacktrace=1"}
_SUMMARY = re.compile(r"FUZZ model=(\S+) seed=(\d+) sequences=(\d+) ok=(\d+) violations=(\d+) crashes=(\d+) "
                      r"hangs=(\d+) sanitizer=(\d+)")


@functools.lru_cache(maxsize=None)
def sanitizers() -> tuple[bool, str]:
    """Whether the C compiler builds and runs a program with ASan + UBSan (libasan, libubsan present), and why not."""
    from fmus.codegen import c_compiler

    with tempfile.TemporaryDirectory() as tmp:
        src, exe = Path(tmp) / "probe.c", Path(tmp) / "probe"
        src.write_text("#include <stdlib.h>\nint main(void) { char *p = malloc(4); p[0] = 0; free(p); return 0; }\n")
        build = subprocess.run([c_compiler(), *SANITIZE, str(src), "-o", str(exe)], capture_output=True, text=True)
        if build.returncode != 0:
            return False, f"{c_compiler()} cannot build with {' '.join(SANITIZE[:1])}: {build.stderr.strip()[:300]}"
        run = subprocess.run([str(exe)], capture_output=True, text=True, env={**os.environ, **_ENV})
        if run.returncode != 0:
            return False, f"a sanitized program does not run here (exit {run.returncode}): {run.stderr.strip()[:300]}"
    return True, ""


def fuzz_binary(fmu: Path, sanitize: bool | None = None) -> Path:
    """The fuzz driver linked with the sources shipped in ``fmu`` (cached by content; sanitized when possible)."""
    from fmus.build import fmi_headers_dir
    from filelock import FileLock

    from fmus.codegen import c_compiler, cache_dir, content_hash

    sanitize = sanitizers()[0] if sanitize is None else sanitize
    with zipfile.ZipFile(fmu) as zf:
        sources = {n[len("sources/"):]: zf.read(n).decode() for n in zf.namelist()
                   if n.startswith("sources/") and n.endswith((".c", ".h"))}
    missing = [u for u in _UNITS if u not in sources]
    if missing:
        raise RuntimeError(f"{fmu.name} ships no {missing} in sources/: the fuzzer cannot be linked with it")
    flags = ["-O1", "-g", "-Wall", "-Wextra", "-DCASADI_SYMBOL_EXPORT=", *(SANITIZE if sanitize else ())]
    model = fmu.stem.rsplit("_fmi", 1)[0]
    key = content_hash(DRIVER.read_text(), c_compiler(), *flags, *(f"{k}\0{v}" for k, v in sorted(sources.items())))
    folder = cache_dir() / "fuzz" / f"{model}-{key[:16]}"
    exe = folder / "fmu_fuzz"
    if exe.is_file():
        return exe
    folder.mkdir(parents=True, exist_ok=True)
    with FileLock(str(folder) + ".lock"):
        if not exe.is_file():
            src = folder / "src"
            src.mkdir(exist_ok=True)
            for name, text in sources.items():
                (src / name).write_text(text)
            tmp = folder / f".fmu_fuzz.{os.getpid()}"
            cmd = [c_compiler(), *flags, f"-I{src}", f"-I{fmi_headers_dir()}", str(DRIVER),
                   *(str(src / u) for u in _UNITS), "-lm", "-o", str(tmp)]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"building the fuzzer failed ({' '.join(cmd)}):\n{proc.stderr}")
            os.replace(tmp, exe)
    return exe


@dataclass
class FuzzRun:
    """The counts of one driver run, its FAIL lines, and its stderr (the sanitizer reports)."""

    model: str
    sequences: int
    ok: int
    violations: int
    crashes: int
    hangs: int
    sanitizer: int
    failures: list = field(default_factory=list)
    stderr: str = ""
    stats: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return self.ok == self.sequences

    def summary(self) -> str:
        s = self.stats
        return (f"{self.model}: {self.sequences} sequences, {self.ok} ok, {self.crashes} crashes, {self.hangs} hangs, "
                f"{self.sanitizer} sanitizer findings, {self.violations} protocol violations; {s.get('calls', 0)} calls "
                f"({s.get('ok', 0)} OK, {s.get('warning', 0)} Warning, {s.get('discard', 0)} Discard, "
                f"{s.get('error', 0)} Error), {s.get('steps', 0)} successful doSteps")


def run_fuzz(exe: Path, sequences: int, seed: int = 1, first: int = 0, timeout: int = 10,
             extra: tuple = ()) -> FuzzRun:
    """Run ``sequences`` seeded call sequences, each in a forked child limited to ``timeout`` s of CPU time."""
    proc = subprocess.run([str(exe), "--seed", str(seed), "--first", str(first), "--sequences", str(sequences),
                           "--timeout", str(timeout), *extra], capture_output=True, text=True,
                          env={**os.environ, **_ENV}, timeout=60 + sequences * (10 * timeout + 1))
    found = _SUMMARY.search(proc.stdout)
    if found is None:
        raise RuntimeError(f"the fuzz driver died (exit {proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    model, _, n, ok, violations, crashes, hangs, sanitizer = found.groups()
    stats: dict = {}
    for line in proc.stdout.splitlines():  # one per passed sequence: the calls it made, by status
        if line.startswith("STATS "):
            for item in line.split()[1:]:
                key, value = item.split("=")
                stats[key] = stats.get(key, 0) + int(value)
    return FuzzRun(model, int(n), int(ok), int(violations), int(crashes), int(hangs), int(sanitizer),
                   [line for line in proc.stdout.splitlines() if line.startswith("FAIL")], proc.stderr, stats)


def fmu_kinds() -> dict:
    """Every FMU kind the toolkit builds (name -> FMI 2 and FMI 3 paths): the shipped models and the test models."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from _fmu_helpers import ball_model, discrete_model, pendulum_model
    from fmus import build_fmu
    from fmus.models.narx import build_narx_fmus
    from fmus.models.pam2 import build_pam2_fmus
    from fmus.models.pgk6 import build_pgk6_fmus
    from test_fmu_narx import _weights

    kinds = {}
    pgk6 = build_pgk6_fmus()
    for name in ("PGK6_Plant", "PGK6_InverseDynamics"):
        kinds[name] = (pgk6[f"{name}_fmi2"], pgk6[f"{name}_fmi3"])
    pam = build_pam2_fmus()
    kinds["PAM2_Plant"] = (pam["PAM2_Plant_fmi2"], pam["PAM2_Plant_fmi3"])
    narx = build_narx_fmus(_weights(), "test", sample_period=0.01)
    kinds["NARX_test"] = (narx["NARX_test_fmi2"], narx["NARX_test_fmi3"])
    for model in (pendulum_model(), discrete_model(), ball_model()):
        kinds[model.name] = (build_fmu(model, 2), build_fmu(model, 3))
    return kinds


def main(argv=None) -> int:
    """``python tests/_fuzz.py [--sequences N] [--seed S]``: fuzz every FMU kind, one summary line each."""
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--timeout", type=int, default=10, help="CPU seconds per sequence before it counts as a hang")
    args = parser.parse_args(argv)
    ok, why = sanitizers()
    print(f"sanitizers: {'ASan + UBSan' if ok else 'none (' + why + ')'}")
    failed = 0
    for name, (fmi2, _) in fmu_kinds().items():
        result = run_fuzz(fuzz_binary(fmi2), args.sequences, seed=args.seed, timeout=args.timeout)
        print(result.summary(), flush=True)
        for line in result.failures[:10]:
            print("   ", line)
        failed += not result.passed
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
