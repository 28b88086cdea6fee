"""Every shell command of README.md's ```bash blocks works, typed as a new user
would, in a scratch folder laid out like a fresh clone (``sweeps/`` and a
``.venv`` link to the environment running the tests).

:data:`RULES` says, for each command, how the test runs it: as written, as a
smaller variant (with the reason), or not at all (with the reason). A README
command without a rule, or a rule without its command, fails
:func:`test_every_readme_command_has_a_rule`, so the README cannot drift from
what is tested. Each command run must exit 0 and create the files it names
(``-o``, ``--out``, ``--output``, ``--md``, ``--json``, ``--plot``) plus the
rule's ``writes``.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: the options whose value is a file or folder the command writes
OUTPUT_OPTIONS = ("-o", "--out", "--output", "--md", "--json", "--plot")


@dataclass(frozen=True)
class Rule:
    #: the command the test runs in its place ("" = as written, None = skipped)
    run: str | None = ""
    #: why it is not run as written (required unless it is)
    why: str = ""
    #: more files it must create, relative to the scratch folder
    writes: tuple[str, ...] = ()
    #: called with the scratch folder before the command (e.g. to shrink a sweep file)
    prepare: Callable[[Path], None] | None = None
    #: called with the scratch folder after it
    check: Callable[[Path], None] | None = None


def _tiny_large_sweep(scratch: Path, name: str = "large_1e8.toml"):
    """A 1e8-point sweep, its six axes cut to 2-4 values (same file, same name)."""
    p = scratch / "sweeps" / name
    text, n = re.subn(
        r"(geomspace\s*=\s*\[[^,\]]+,[^,\]]+,\s*)(\d+)(\s*\])",
        lambda m: f"{m.group(1)}{min(int(m.group(2)), 4)}{m.group(3)}",
        p.read_text(),
    )
    assert n == 6, f"{p}: expected 6 geomspace axes to shrink, found {n}"
    p.write_text(text)


def _small_uncertain_sweep(scratch: Path):
    """The robust example with 5 x 5 designs and 200 samples (same file, same name)."""
    p = scratch / "sweeps" / "paper_uncertain.toml"
    text = p.read_text()
    assert text.count("151]") == 2 and "samples = 10000" in text, p
    p.write_text(text.replace("151]", "5]").replace("samples = 10000", "samples = 200"))


def _same_guidelines_as_the_paper_job(scratch: Path):
    # `rtobjax paper` writes what `rtobjax guidelines` writes for its four atlases
    for name in ("GUIDELINES.md", "guidelines.json"):
        assert (scratch / name).read_text() == (scratch / "results" / "paper" / name).read_text(), name


def _paper_report_from_its_atlases(scratch: Path):
    # the report's images and numbers (tests/test_paper.py's checks, on this run)
    from test_paper import check_paper_report

    check_paper_report(scratch / "results" / "paper" / "REPORT.md", grid=5)


def _large_atlas_is_whole(scratch: Path, name: str = "large_1e8.h5"):
    import h5py

    with h5py.File(scratch / "results" / "large" / name, "r") as f:
        assert f["stable"].shape == (4, 4, 4, 4, 4, 4)


_PAPER_OUT = (
    "REPORT.md",
    "GUIDELINES.md",
    "guidelines.json",
    "summary_fractions.png",
    "fig8a.png",
    "fig9.png",
    "pareto.png",
)
_PAPER_KEYS = ("fig4_soft", "fig5_medium", "fig6_hard", "fig7_hardest")
_PAPER_FIGS = [f"{k}_{v}.png" for k in _PAPER_KEYS for v in ("paper", "truth", "maps", "bandwidth", "margins")]
_PAPER_ATLASES = [f"atlases/{k}.h5" for k in _PAPER_KEYS]

#: every command of the README's ```bash blocks (comments dropped, `&&` chains split) -> how it is run
RULES: dict[str, Rule] = {
    "python3 -m venv .venv": Rule(None, "CI (.ci/run) creates the environment; the scratch .venv links to it"),
    ".venv/bin/pip install -e .": Rule(
        None, "installing is CI's own step (tests/test_wheel.py checks a non-editable install)"
    ),
    ".venv/bin/pip install -e '.[test]'": Rule(None, "installing is CI's own step"),
    ".venv/bin/python -m pytest": Rule(None, "the test suite itself: CI runs it, from inside it would recurse"),
    ".venv/bin/rtobjax paper -o results/paper": Rule(
        ".venv/bin/rtobjax paper -o results/paper --grid 5 --quiet",
        "the 151 x 151 grid takes ~1 min on 2 cores; --grid 5 runs every step of the job",
        writes=tuple(f"results/paper/{f}" for f in (*_PAPER_OUT, *_PAPER_FIGS, *_PAPER_ATLASES)),
        check=_paper_report_from_its_atlases,
    ),
    "rtobjax plot results/paper/atlases/fig4_soft.h5 --metric spectral_abscissa --where J=0.0072 --where K_p=400 "
    "-o sa.png": Rule(),
    "rtobjax point sweeps/paper_fig6_hard.toml --where J=0.0072 --where K_p=400 --where g_d=301.995 "
    "--where g_r=301.995 -o point.png --json point.json": Rule(
        run=None,
        why="tests/test_cli_point.py runs `rtobjax point` on a sweep file and an atlas (its 30-40 s are "
        "compiles, the same for this sweep)",
    ),
    "rtobjax sweep sweeps/paper_fig6_hard.toml -o hard.h5": Rule(),
    "rtobjax info hard.h5": Rule(),
    "rtobjax plot hard.h5 --metric spectral_abscissa --x g_d --y g_r --where J=0.0072 --where K_p=400 -o map.png": (
        Rule()
    ),
    "rtobjax guidelines results/paper/atlases/*.h5 -o GUIDELINES.md --json guidelines.json": Rule(
        check=_same_guidelines_as_the_paper_job
    ),
    "rtobjax simulate --preset hard --set K_p=400,1000 -o step.h5 --plot step.png": Rule(),
    "rtobjax tune tunes/paper_robust.toml -o result.json --plot result.png": Rule(
        run=None,
        why="tests/test_tune.py runs `rtobjax tune -o --plot` on a smaller problem of the same kind (the "
        "example's 1024 starts over 3 variables take ~3 min on 2 cores)",
    ),
    "rtobjax bench": Rule(
        "rtobjax bench core --quick",
        "all sections at full size take many minutes; test_readme_bench_every_section (slow) runs them --quick",
    ),
    "rtobjax sweep sweeps/large_1e8.toml -o results/large/large_1e8.h5": Rule(
        "",
        "as written, on the same file with its axes cut to 4 values (4^6 points instead of 1e8)",
        prepare=_tiny_large_sweep,
        check=_large_atlas_is_whole,
    ),
    "rtobjax sweep sweeps/joint_routh_1e8.toml -o results/large/joint_routh_1e8.h5": Rule(
        "",
        "as written, on the same file with its axes cut to 4 values (4^6 points instead of 1e8)",
        prepare=lambda scratch: _tiny_large_sweep(scratch, "joint_routh_1e8.toml"),
        check=lambda scratch: _large_atlas_is_whole(scratch, "joint_routh_1e8.h5"),
    ),
    "rtobjax simulate --preset hard --set J=0.0072 --set K_p=0.1,400 -o traj.h5 --plot fig8.png": Rule(),
    "rtobjax sweep sweeps/paper_uncertain.toml -o results/robust/paper_uncertain.h5": Rule(
        "",
        "as written, on the same file with 5 x 5 designs and 200 samples (151 x 151 x 10,000 take ~1 min)",
        prepare=_small_uncertain_sweep,
    ),
    "rtobjax guidelines results/robust/paper_uncertain.h5 -o results/robust/guidelines.md --json "
    "results/robust/guidelines.json --robust-plot results/robust/paper_uncertain.png": Rule(
        writes=("results/robust/paper_uncertain.png",)
    ),
    "rtobjax guidelines A.h5 [B.h5 ...] [-o OUT.md] [--json OUT.json] [--kp-factor 2] [--min-bandwidth X] "
    "[--max-cutoff G]": Rule(
        "rtobjax guidelines results/paper/atlases/fig4_soft.h5 results/paper/atlases/fig6_hard.h5 "
        "--md OUT.md --json OUT.json --kp-factor 2 --min-bandwidth 100 --max-cutoff 1000",
        "a synopsis: two of the paper's atlases for A.h5 B.h5, every option given",
    ),
}


def readme_commands(text: str) -> list[str]:
    """The commands of the ```bash blocks in order: one per line, a trailing
    ``# comment`` dropped, ``&&`` chains split, blanks collapsed."""
    out = []
    for block in re.findall(r"^```bash[ \t]*\n(.*?)^```", text, flags=re.M | re.S):
        for line in block.splitlines():
            line = re.sub(r"(^|\s)#.*$", "", line).strip()
            for part in line.split("&&"):
                if part.strip():
                    out.append(" ".join(part.split()))
    return out


def named_outputs(cmd: str) -> list[str]:
    """The paths a command names after an output option."""
    toks = shlex.split(cmd)
    return [toks[i + 1] for i, t in enumerate(toks[:-1]) if t in OUTPUT_OPTIONS]


def test_every_readme_command_has_a_rule():
    cmds = readme_commands(README.read_text())
    assert len(cmds) >= 10, f"found only {len(cmds)} commands in README.md's ```bash blocks: the parser is broken"
    missing = [c for c in cmds if c not in RULES]
    assert not missing, "README commands without a rule in tests/test_readme.py RULES:\n" + "\n".join(missing)
    stale = [c for c in RULES if c not in cmds]
    assert not stale, "RULES for commands the README no longer has:\n" + "\n".join(stale)
    for c, r in RULES.items():
        assert r.why or r.run == "", f"{c!r}: a rule that changes or skips a command needs its reason"


def test_readme_parser():
    text = "x\n```bash\na b  # c\n\nd && e\n```\n```toml\nf = 1\n```\n```bash\ng '#h' x#y\n```\n"
    assert readme_commands(text) == ["a b", "d", "e", "g '#h' x#y"]
    assert named_outputs("rtobjax x --md A.md -o b.h5 --plot c.png --x g_d") == ["A.md", "b.h5", "c.png"]


def _scratch(tmp_path: Path) -> tuple[Path, dict]:
    scratch = tmp_path / "clone"
    scratch.mkdir()
    shutil.copytree(ROOT / "sweeps", scratch / "sweeps", ignore=shutil.ignore_patterns("__pycache__"))
    (scratch / ".venv").symlink_to(Path(sys.prefix), target_is_directory=True)
    bindir = Path(sys.executable).parent
    if not (bindir / "rtobjax").exists():
        pytest.fail(f"{bindir}/rtobjax does not exist: install rtobjax into the test environment (pip install -e .)")
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}", "MPLBACKEND": "Agg"}
    env.pop("RTOBJAX_PAPER_GRID", None)
    return scratch, env


def _run(readme_cmd: str, rule: Rule, scratch: Path, env: dict, timings: list) -> str | None:
    """Run one command; returns a failure message or None."""
    cmd = readme_cmd if rule.run == "" else rule.run
    if rule.prepare:
        rule.prepare(scratch)
    outs = [*named_outputs(cmd), *rule.writes]
    before = [o for o in outs if (scratch / o).exists()]
    if before:
        return f"{cmd}: its outputs exist before it runs: {before}"
    t = time.perf_counter()
    r = subprocess.run(["bash", "-c", cmd], cwd=scratch, env=env, capture_output=True, text=True, timeout=600)
    timings.append((time.perf_counter() - t, cmd))
    if r.returncode != 0:
        return f"{cmd}: exit {r.returncode}\n{r.stderr[-3000:]}"
    missing = [
        o for o in outs if not (scratch / o).exists() or ((scratch / o).is_file() and not (scratch / o).stat().st_size)
    ]
    if missing:
        return f"{cmd}: did not write {missing}"
    if rule.check:
        try:
            rule.check(scratch)
        except AssertionError as e:
            return f"{cmd}: {e}"
    return None


@pytest.mark.heavy
def test_readme_commands_run(tmp_path):
    cmds = readme_commands(README.read_text())
    missing = [c for c in cmds if c not in RULES]
    assert not missing, f"no rule for {missing} (see test_every_readme_command_has_a_rule)"
    scratch, env = _scratch(tmp_path)
    failures, timings = [], []
    for c in cmds:
        rule = RULES[c]
        if rule.run is None:
            print(f"skipped: {c}  ({rule.why})")
            continue
        err = _run(c, rule, scratch, env, timings)
        if err:
            failures.append(err)
    for sec, c in timings:
        print(f"{sec:6.1f} s  {c}")
    assert not failures, "\n\n".join(failures)


@pytest.mark.slow
def test_readme_bench_every_section(tmp_path):
    """`rtobjax bench` with every section, at --quick sizes (~3 min on 2 cores)."""
    scratch, env = _scratch(tmp_path)
    err = _run("rtobjax bench", Rule("rtobjax bench --quick --out bench.md", "every section, small"), scratch, env, [])
    assert err is None, err
    text = (scratch / "bench.md").read_text()
    heads = {"core": "## core:", "sweep": "### Sweep engine", "gpu": "### Accelerator", "sim": "## sim:"}
    for section, head in {**heads, "loops": "## loops:", "tune": "## tune:"}.items():
        assert head in text, f"bench.md has no {section} section ({head!r})"


def test_sweep_output_under_a_file_is_one_line(tmp_path, capsys):
    """`rtobjax sweep -o` creates missing folders (the README's results/large); where it cannot, one error line."""
    from rtobjax.cli import main

    (tmp_path / "f").write_text("a file, not a folder")
    sw = tmp_path / "s.toml"
    sw.write_text("[params]\ng_d = [100, 300]\n")
    with pytest.raises(SystemExit) as e:
        main(["sweep", str(sw), "-o", str(tmp_path / "f" / "sub" / "a.h5"), "--quiet"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"rtobjax: error: --output {tmp_path / 'f' / 'sub' / 'a.h5'}: cannot create folder")
    assert "\n" not in err and not (tmp_path / "f" / "sub").exists()
