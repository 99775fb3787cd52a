"""Mutation testing with mutmut: the score per module and the survivors (``./dev mutate``).

    ./dev mutate [PATH ...] [-- PYTEST_ARGS ...]
    ./dev mutate --count [PATH ...]     the mutants per module and function, generated only (no tests run)
    ./dev mutate --sample N[:SEED] [PATH ...] [-- PYTEST_ARGS ...]   a uniform random sample, with its interval
    ./dev mutate --merge DIR ...        one score over several scratch copies (killed by any selection)

PATH: source files (or globs) to mutate, default the ``only_mutate`` list of ``[tool.mutmut]`` in
pyproject.toml (engine/ less its meshes and plotting; app/errors.py, app/api/stream.py, app/pool.py).
PYTEST_ARGS: the tests that judge the mutants, default every test but the browser, Docker and
live-server ones. mutmut runs, for each mutant, only the tests of that selection that call the
mutated function (it records which do in a first run of the selection), so a targeted selection
(``./dev mutate engine/planning/footsteps.py -- tests/test_planning.py``) is what makes a module's
run short on a small machine; a mutant that only tests outside the selection would kill then
counts as a survivor.

QUADGAIT_MUTATION_CHILDREN: mutants run at once (default 1: the machine is shared).
QUADGAIT_MUTATION_NAMES: a file of mutant names (one a line) to judge (again), not every mutant.
QUADGAIT_MUTATION_DIR: the scratch copy (default .mutation/); one per module keeps each module's results.
mutmut keeps every mutant's result, also when tests were added since: to judge a module again with
new tests, remove its scratch copy (or name a fresh one).

mutmut copies the sources into ``mutants/`` beside the pyproject.toml it reads; so that the
repository stays untouched, everything runs in a scratch copy, ``.mutation/`` (git-ignored), whose
pyproject.toml gets the selection. ``shared`` beside the scratch copy points at the repository's
neighbour ``../shared`` (HRP-4C), as for the repository itself.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRATCH = Path(
    os.environ.get("QUADGAIT_MUTATION_DIR", ROOT / ".mutation")
)  # another one runs a second selection beside
COPIED = ("engine", "app", "tests", "robots", "static")
MUTMUT = str(Path(sys.executable).with_name("mutmut"))
KILLED = {"killed", "timeout", "segfault"}  # a mutant the tests noticed (a hang or a crash is noticed)
_KILLED_CODES = (1, 3, 36, -24, 24, 152, 255, -11, -9)  # mutmut's exit codes of those (mutmut.stats)


def _toml_list(values) -> str:
    return "[" + ", ".join('"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"' for v in values) + "]"


def prepare(paths: list[str], tests: list[str]) -> dict:
    """The scratch copy with a [tool.mutmut] for this selection; returns that section."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    conf = dict(project["tool"]["mutmut"])
    if paths:
        conf["only_mutate"] = [p if p.endswith((".py", "*")) else p.rstrip("/") + "/*" for p in paths]
    if tests:
        conf["pytest_add_cli_args_test_selection"] = tests
    SCRATCH.mkdir(exist_ok=True)
    # mutmut keeps which tests call which function from its first run: a new selection needs a new one
    stamp = SCRATCH / "selection.txt"
    selection = repr((conf["only_mutate"], conf["pytest_add_cli_args_test_selection"]))
    if not stamp.is_file() or stamp.read_text() != selection:
        shutil.rmtree(SCRATCH / "mutants", ignore_errors=True)
        stamp.write_text(selection)
    for name in COPIED:
        # copy2 keeps the modification times, so that mutmut's caches of unchanged files stay valid
        shutil.rmtree(SCRATCH / name, ignore_errors=True)
        shutil.copytree(
            ROOT / name, SCRATCH / name, copy_function=shutil.copy2, ignore=shutil.ignore_patterns("__pycache__")
        )
    # the tests look for ../shared beside the repository root: for the copy in mutants/ that is .mutation/shared
    shared = ROOT.parent / "shared"
    if shared.is_dir() and not (SCRATCH / "shared").exists():
        (SCRATCH / "shared").symlink_to(shared)
    text = (ROOT / "pyproject.toml").read_text()
    text = text[: text.index("[tool.mutmut]")] if "[tool.mutmut]" in text else text
    lines = ["[tool.mutmut]"] + [
        f"{k} = {_toml_list(v) if isinstance(v, list) else repr(v).lower() if isinstance(v, bool) else repr(v)}"
        for k, v in conf.items()
    ]
    (SCRATCH / "pyproject.toml").write_text(text + "\n".join(lines) + "\n")
    return conf


def results() -> dict[str, list[tuple[str, str]]]:
    """{module: [(mutant, status)]} of every generated mutant."""
    out = subprocess.run([MUTMUT, "results", "--all", "true"], cwd=SCRATCH, capture_output=True, text=True)
    per: dict[str, list[tuple[str, str]]] = defaultdict(list)
    for line in out.stdout.splitlines():
        m = re.match(r"\s*(\S+?)\.(x_|xǁ)(\S+): (.+)$", line)
        if m:
            per[m.group(1)].append((f"{m.group(1)}.{m.group(2)}{m.group(3)}", m.group(4).strip()))
    return per


_DIFFS = """
import json, sys
from mutmut.__main__ import get_diff_for_mutant
out = {}
for name in json.loads(sys.stdin.read()):
    try:
        out[name] = get_diff_for_mutant(name)
    except Exception as e:
        out[name] = f"? {e}"
print(json.dumps(out))
"""


def changed_lines(mutants: list[str]) -> dict[str, str]:
    """{mutant: its mutated line as ``- old | + new``}, from one process (``mutmut show`` costs a start each)."""
    import json

    out = subprocess.run(
        [sys.executable, "-c", _DIFFS], cwd=SCRATCH, input=json.dumps(mutants), capture_output=True, text=True
    )
    try:
        diffs = json.loads(out.stdout.splitlines()[-1])
    except (IndexError, ValueError):
        return {m: "?" for m in mutants}
    lines = {}
    for name, diff in diffs.items():
        body = [ln for ln in diff.splitlines() if ln[:1] in "+-" and not ln.startswith(("---", "+++"))]
        lines[name] = " | ".join(ln[:1] + " " + ln[1:].strip() for ln in body)[:300]
    return lines


def generated(paths: list[str]) -> dict[str, list[str]]:
    """{source file: [mutant key as mutmut names it]} for PATH (default ``only_mutate``), generated only."""
    import fnmatch

    from mutmut.mutation.file_mutation import mutate_file_contents

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mutmut"]
    wanted = [p if p.endswith((".py", "*")) else p.rstrip("/") + "/*" for p in paths] or project["only_mutate"]
    files = sorted(
        f.relative_to(ROOT).as_posix()
        for src in project["source_paths"]
        for f in (ROOT / src).rglob("*.py")
        if any(fnmatch.fnmatch(f.relative_to(ROOT).as_posix(), w) for w in wanted)
        and not any(fnmatch.fnmatch(f.relative_to(ROOT).as_posix(), d) for d in project.get("do_not_mutate", []))
    )
    out = {}
    for name in files:
        module = name[: -len(".py")].replace("/", ".")
        out[name] = [f"{module}.{m}" for m in mutate_file_contents(name, (ROOT / name).read_text()).mutant_names]
    return out


def count(paths: list[str]) -> int:
    """Generates the mutants of PATH (no tests run) and prints how many each module and function has."""
    total = 0
    for name, keys in generated(paths).items():
        per: dict[str, int] = defaultdict(int)
        for m in keys:
            per[m.rpartition(".")[2].rpartition("__mutmut_")[0]] += 1
        n = len(keys)
        total += n
        top = ", ".join(
            f"{f.replace('xǁ', '').replace('ǁ', '.')}: {k}" for f, k in sorted(per.items(), key=lambda x: -x[1])[:4]
        )
        print(f"{name:<40} {n:>5}   ({top})")
    print(f"{'all':<40} {total:>5}")
    return 0


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of a proportion k / n (a sample's mutation score)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * ((p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5) / (1 + z * z / n)
    return centre - half, centre + half


def sample_names(paths: list[str], size: int, seed: int) -> list[str]:
    """``size`` mutants drawn uniformly (without replacement, seeded) from every mutant of PATH."""
    import random

    keys = sorted(k for ks in generated(paths).values() for k in ks)
    return sorted(random.Random(seed).sample(keys, min(size, len(keys))))


def merge(dirs: list[str]) -> int:
    """The score per module over several scratch copies of the same sources (e.g. a quick selection
    that judged every mutant, and a slower one that judged its survivors): a mutant counts as
    killed if any selection's tests killed it, and as judged if any judged it."""
    import json

    status: dict[str, dict[str, str]] = defaultdict(dict)  # module file -> {mutant: best status}
    for d in dirs:
        for meta in sorted((Path(d) / "mutants").rglob("*.py.meta")):
            module = meta.relative_to(Path(d) / "mutants").as_posix()[: -len(".meta")]
            for key, code in json.loads(meta.read_text())["exit_code_by_key"].items():
                s = "not checked" if code in (None, 34) else "killed" if code in _KILLED_CODES else "left"
                old = status[module].get(key, "not checked")
                status[module][key] = s if old != "killed" and s != "not checked" else old
    for module, rows in sorted(status.items()):
        judged = [s for s in rows.values() if s != "not checked"]
        k = sum(s == "killed" for s in judged)
        score = f"{100.0 * k / len(judged):5.1f} %" if judged else "  n/a"
        print(f"{module:<40} {k:>6} / {len(judged):<6} judged  {score}   ({len(rows) - len(judged)} not judged)")
    return 0


def main(argv: list[str]) -> int:
    if argv[:1] in (["-h"], ["--help"]):
        print(__doc__)  # never a run: an unknown first word would otherwise start one over every mutant
        return 0
    if argv[:1] == ["--count"]:
        return count(argv[1:])
    if argv[:1] == ["--merge"]:
        return merge(argv[1:])
    names: list[str] = []
    sampled = False
    if os.environ.get("QUADGAIT_MUTATION_NAMES"):
        # a file of mutant names (one a line): judge these again (e.g. the survivors of a quicker
        # selection, by the slower tests this selection adds)
        names = Path(os.environ["QUADGAIT_MUTATION_NAMES"]).read_text().split()
    if argv[:1] == ["--sample"]:
        # --sample N[:SEED]: judge a uniform random sample of the mutants (an estimate of the score
        # of a tree too large to judge whole, with its 95 % interval); SEED default 18
        size, _, seed = argv[1].partition(":")
        argv = argv[2:]
        i = argv.index("--") if "--" in argv else len(argv)
        names = sample_names(argv[:i], int(size), int(seed or 18))
        sampled = True
    if "--" in argv:
        i = argv.index("--")
        paths, tests = argv[:i], argv[i + 1 :]
    else:
        paths, tests = argv, []
    conf = prepare(paths, tests)
    print(
        f"mutating {conf['only_mutate']}\njudged by pytest {' '.join(conf['pytest_add_cli_args_test_selection'])}",
        flush=True,
    )
    run = subprocess.run(
        ["nice", MUTMUT, "run", "--max-children", os.environ.get("QUADGAIT_MUTATION_CHILDREN", "1"), *names],
        cwd=SCRATCH,
    )
    per = results()
    wanted = [re.compile(fnmatch_to_regex(p)) for p in conf["only_mutate"]]
    total_k = total_n = 0
    print("\nmodule                                   killed / mutants   score   (survivors below)")
    survivors = []
    for module in sorted(per):
        path = module.replace(".", "/") + ".py"
        if not any(w.fullmatch(path) for w in wanted):
            continue
        rows = [(n, s) for n, s in per[module] if s not in ("skipped", "not checked")]
        killed = sum(s in KILLED for _, s in rows)
        total_k, total_n = total_k + killed, total_n + len(rows)
        score = f"{100.0 * killed / len(rows):5.1f} %" if rows else "  n/a"
        unchecked = sum(s == "not checked" for _, s in per[module])
        print(
            f"{path:<40} {killed:>6} / {len(rows):<8} {score}" + (f"   ({unchecked} not checked)" if unchecked else "")
        )
        survivors += [(n, s) for n, s in rows if s not in KILLED]
    if total_n:
        print(f"{'all':<40} {total_k:>6} / {total_n:<8} {100.0 * total_k / total_n:5.1f} %")
    if sampled:
        status = {n: s for rows in per.values() for n, s in rows}
        judged = [status[n] for n in names if status.get(n) not in (None, "skipped", "not checked")]
        k = sum(s in KILLED for s in judged)
        lo, hi = wilson(k, len(judged))
        print(
            f"random sample: {k} killed / {len(judged)} judged of {len(names)} drawn = "
            f"{100.0 * k / max(1, len(judged)):.1f} % (95 % Wilson interval {100 * lo:.1f}-{100 * hi:.1f} %)"
        )
    if survivors:
        print(f"\nsurvivors ({len(survivors)}; `cd {SCRATCH} && {MUTMUT} show NAME` for the diff):")
        lines = changed_lines([n for n, _ in survivors])
        for name, status in survivors:
            print(f"  {name} [{status}]: {lines.get(name, '?')}")
    return run.returncode


def fnmatch_to_regex(pattern: str) -> str:
    import fnmatch

    return fnmatch.translate(pattern)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
