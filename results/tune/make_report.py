"""Write results/tune/REPORT.md from the tune results in this folder.

Run after the three tunes (README, "Design by gradient"):

    rtobjax tune tunes/paper_robust.toml -o results/tune/paper_robust.json --plot results/tune/paper_robust.png
    rtobjax tune tunes/joint_robust.toml -o results/tune/joint_robust.json --plot results/tune/joint_robust.png
    rtobjax tune tunes/sensing_robust.toml -o results/tune/sensing_robust.json --plot results/tune/sensing_robust.png
    python results/tune/make_report.py

The paper's nominal design (g_d = g_r = 300 rad/s, K_p = 400) is evaluated
here with ``rtobjax.frequency`` on the same loop and cases.
"""

import json
from pathlib import Path

import rtobjax as r

HERE = Path(__file__).parent
KEYS = ("force_bandwidth", "gain_margin", "phase_margin", "sensitivity_peak", "force_peak")
HEAD = ("force bandwidth [rad/s]", "GM [dB]", "PM [deg]", "Ms", "force peak [dB]")
NOMINAL = {"g_d": 300.0, "g_r": 300.0, "K_p": 400.0}


def fmt(v):
    if isinstance(v, str):
        return v
    return f"{v:.4g}"


def metrics(loop, case_values, fixed, design):
    p = loop.params(**{**loop.defaults(), **fixed, **case_values, **design})
    out = r.frequency(p, loop)
    return {k: float(out[k]) for k in KEYS} | {"stable": bool(out["stable"])}


def meets(m, constraints):
    ok = m["stable"]
    for c in constraints:
        name, op, val = c.split()
        ok &= (m[name] >= float(val)) if op == ">=" else (m[name] <= float(val))
    return ok


def section(name, res, fixed):
    loop = r.get_loop(res["loop"])
    lines = [f"## {name}: `{res['tune']}` (loop `{res['loop']}`)", ""]
    lines.append(f"Tune file `tunes/{name}.toml`; constraints in every case: {', '.join(res['constraints'])}; "
                 f"objective: maximise the worst-case force bandwidth over {', '.join(res['cases'])}.")  # fmt: skip
    lines.append("")
    lines.append(f"- {res['message']}; {res['starts']} starts ({res['initially_feasible']} feasible as drawn), "
                 f"{res['converged']} converged to {res['distinct_optima']} distinct optima, "
                 f"{res['iterations']} iterations, {res['seconds']:.0f} s (compilation included).")  # fmt: skip
    d = res["design"]
    lines.append("- tuned: " + ", ".join(f"{k} = {fmt(v)}" for k, v in d.items()) + "; nominal: "
                 + ", ".join(f"{k} = {fmt(v)}" for k, v in NOMINAL.items()))  # fmt: skip
    lines.append("")
    lines.append("| case | design | " + " | ".join(HEAD) + " | meets all |")
    lines.append("|---|---|" + "---|" * (len(HEAD) + 1))
    worst = {}
    for case, vals in res["case_values"].items():
        same_kp = {**NOMINAL, "K_p": d.get("K_p", NOMINAL["K_p"])}
        rows = (("tuned", d), ("nominal 300/300, K_p 400", NOMINAL), ("300/300 at the tuned K_p", same_kp))
        for label, des in rows:
            m = metrics(loop, vals, fixed, des)
            worst.setdefault(label, []).append(m["force_bandwidth"] if m["stable"] else float("nan"))
            row = [fmt(m[k]) if m["stable"] else "unstable" for k in KEYS]
            lines.append(
                f"| {case} | {label} | " + " | ".join(row) + f" | {'yes' if meets(m, res['constraints']) else 'no'} |"
            )
    lines.append("")
    t, n, _same = (min(v) if all(x == x for x in v) else float("nan") for v in worst.values())
    if n == n:
        lines.append(f"Worst-case force bandwidth: tuned {t:.4g} rad/s, nominal {n:.4g} rad/s ({t / n:.3g}x).")
    else:
        lines.append(f"Worst-case force bandwidth: tuned {t:.4g} rad/s; the nominal is unstable in a case.")
    lines.append("")
    lines.append(f"![{name}]({name}.png)")
    lines.append("")
    return lines


FIXED = {"paper_robust": {"J": 0.0072}, "joint_robust": {}, "sensing_robust": {"J": 0.0072}}


def main():
    lines = ["# Design by gradient: tuned designs vs the paper's nominal", "",
             "Written by `python results/tune/make_report.py` from the `rtobjax tune` results in this folder. "
             "Every number is recomputed here with `rtobjax.frequency` at the stated design.", ""]  # fmt: skip
    for name, fixed in FIXED.items():
        path = HERE / f"{name}.json"
        if path.exists():
            lines += section(name, json.loads(path.read_text()), fixed)
    (HERE / "REPORT.md").write_text("\n".join(lines))
    print(f"wrote {HERE / 'REPORT.md'}")


if __name__ == "__main__":
    main()
