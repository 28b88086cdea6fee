"""The ``[uncertainty]`` table and the ``robust`` group's options are fully
checked when the sweep file is parsed: every bad input is one line naming
the file and the key, exit status 2, and no atlas or journal (no compile
needed)."""

import pytest
from helpers import one_line_error, run_cli

from rtobjax.sweeping.spec import parse_sweep

GOOD = """
[sweep]
metrics = ["robust"]
[params]
K_env = 100
B = 0.01
K_p = 400
g_d = { geomspace = [10, 10000, 3] }
g_r = { geomspace = [10, 10000, 3] }
[uncertainty]
samples = 100
seed = 1
K_env = { loguniform = [10, 1000] }
B = { uniform = [0.005, 0.05] }
J = { relative = 0.2 }
"""


def test_good_file_parses():
    s = parse_sweep(GOOD)
    u = s.uncertainty
    assert u.fields == ("K_env", "B", "J") and u.kinds == ("loguniform", "uniform", "relative")
    assert u.samples.shape == (100, 3) and u.mult == (0, 0, 0)
    assert set(s.outputs()) >= {"stable_probability", "robust_margin", "worst_K_env", "worst_B", "worst_J"}


@pytest.mark.parametrize(
    "edit, key",
    [
        (("K_env = 100\n", "K_env = [10, 100]\n"), "uncertainty.K_env"),  # also an axis
        (("{ uniform = [0.005, 0.05] }", "{ uniform = [-0.01, 0.05] }"), "uncertainty.B.uniform"),
        (("{ loguniform = [10, 1000] }", "{ loguniform = [0, 1000] }"), "uncertainty.K_env.loguniform"),
        (("{ loguniform = [10, 1000] }", "{ loguniform = [1000, 10] }"), "uncertainty.K_env.loguniform"),
        (("{ loguniform = [10, 1000] }", "{ loguniform = [200, 1000] }"), "uncertainty.K_env.loguniform"),
        (("{ relative = 0.2 }", "{ relative = 1.5 }"), "uncertainty.J.relative"),
        (("{ relative = 0.2 }", "{ relative = -0.2 }"), "uncertainty.J.relative"),
        (("{ relative = 0.2 }", "{ normal = [0.00072, 0] }"), "uncertainty.J.normal"),
        (("{ relative = 0.2 }", "{ normal = [-1, 0.1] }"), "uncertainty.J.normal"),
        (("{ relative = 0.2 }", "{ gamma = [1, 2] }"), "uncertainty.J"),
        (("{ relative = 0.2 }", "[0.1, 0.2]"), "uncertainty.J"),
        (("J = { relative", "J_x = { relative"), "uncertainty.J_x"),
        (("J = { relative", "J_n = { relative"), "uncertainty.J_n"),
        (("samples = 100", "samples = 0"), "uncertainty.samples"),
        (("samples = 100", "samples = 2.5"), "uncertainty.samples"),
        (("samples = 100\n", ""), "uncertainty.samples"),
        (("seed = 1", "seed = -1"), "uncertainty.seed"),
        (('metrics = ["robust"]', 'metrics = ["stability"]'), "uncertainty"),
        (('metrics = ["robust"]', 'metrics = ["robust"]\ncompute_dtype = "float32"'), "sweep.compute_dtype"),
        (("[uncertainty]", "[options.robust]\ngap = 2.0\n[uncertainty]"), "options.robust.gap"),
        (("[uncertainty]", "[options.robust]\nsubdivisions = 0\n[uncertainty]"), "options.robust.subdivisions"),
        (("[uncertainty]", "[options.robust]\nmargin = 1\n[uncertainty]"), "options.robust.margin"),
        (("[uncertainty]", "[options.robust]\nmax_margin = -1.0\n[uncertainty]"), "options.robust.max_margin"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_no_file(tmp_path, edit, key):
    old, new = edit
    assert old in GOOD
    text = GOOD.replace(old, new, 1)
    f = tmp_path / "bad.toml"
    f.write_text(text)
    out = tmp_path / "atlas.h5"
    code, _, err = run_cli("sweep", str(f), "-o", str(out), "--quiet")
    line = one_line_error(code, err, str(f), key)
    assert not out.exists() and list(tmp_path.iterdir()) == [f], line


def test_robust_without_uncertainty_names_the_table(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(GOOD.split("[uncertainty]")[0])
    code, _, err = run_cli("sweep", str(f), "-o", str(tmp_path / "a.h5"))
    one_line_error(code, err, "uncertainty", "robust")
