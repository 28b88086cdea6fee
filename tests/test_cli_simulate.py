"""``rtobjax simulate``: files written, read back equal to the library, and
bad input is one line, exit 2, no file left behind."""

import subprocess
import sys

import h5py
import numpy as np
import pytest

import rtobjax as r
from rtobjax.cli.main import main
from rtobjax.simulation.simulate import simulate


def _run(args, capsys):
    with pytest.raises(SystemExit) as e:
        main(args)
    return e.value.code, capsys.readouterr()


def test_h5_csv_and_plot(tmp_path):
    h5, csv, png = tmp_path / "a.h5", tmp_path / "a.csv", tmp_path / "a.png"
    args = [
        "simulate",
        "--preset",
        "hard",
        "--set",
        "J=0.0072",
        "--set",
        "K_p=0.1,400",
        "--t-end",
        "0.5",
        "--n-steps",
        "500",
    ]
    main([*args, "-o", str(h5), "--plot", str(png)])
    main([*args, "--out", str(csv), "--decimate", "5"])  # the old spelling still works
    ref = simulate(r.Params.preset("hard", J=0.0072, K_p=np.array([0.1, 400.0])), t_end=0.5, n_steps=500)
    with h5py.File(h5) as f:
        np.testing.assert_allclose(f["tau_ext_hat"][:], np.asarray(ref.tau_ext_hat), rtol=1e-12)
        np.testing.assert_array_equal(f["K_p"][:], [0.1, 400.0])
    data = np.genfromtxt(csv, delimiter=",", names=True)
    assert len(data) == 2 * 101
    np.testing.assert_allclose(data["tau_ext_hat"][101:], np.asarray(ref.tau_ext_hat)[1, ::5], rtol=1e-12)
    assert png.stat().st_size > 10000


def test_digital_and_nonlinear(tmp_path):
    out = tmp_path / "d.h5"
    main(
        [
            "simulate",
            "--preset",
            "medium",
            "--set",
            "K_p=400",
            "--T-s",
            "1e-4",
            "--i-max",
            "5",
            "--t-end",
            "0.1",
            "--out",
            str(out),
        ]
    )
    with h5py.File(out) as f:
        assert f["time"].shape == (1001,) and np.max(np.abs(f["i"][:])) <= 5.0
        assert f["T_s"][()] == 1e-4 and f["i_max"][()] == 5.0
    main(
        [
            "simulate",
            "--preset",
            "medium",
            "--theta-c",
            "0.002",
            "--t-end",
            "0.1",
            "--n-steps",
            "200",
            "--out",
            str(out),
        ]
    )


@pytest.mark.heavy
def test_step_unstable_is_reported_and_recorded(tmp_path, capsys):
    # observers at 3e4 rad/s: the 0.5 ms grid needs 16 RK4 substeps
    # (h |lambda| <= 1, tests/test_nonlinear.py); capped at 4 the step is
    # outside RK4's stability region, which the command says and the file records
    args = ["simulate", "--preset", "medium", "--set", "K_p=400", "--set", "g_d=3e4,100", "--set", "g_r=3e4,100"]
    args += ["--i-max", "10", "--t-end", "0.05", "--n-steps", "100", "--quiet"]
    nl = tmp_path / "nl.nc"
    for cap_, want in (("4", [1, 0]), ("64", [0, 0])):
        main([*args, "--max-substeps", cap_, "-o", str(nl)])
        err = capsys.readouterr().err
        with h5py.File(nl) as f:
            assert list(f["step_unstable"][:]) == want
            substeps = int(f.attrs["rk4_substeps"])
            tau = f["tau_ext_hat"][:]
        warned = [ln for ln in err.splitlines() if ln.startswith("warning:")]
        if any(want):
            assert substeps == 4 and len(warned) == 1
            assert "1 of 2 point(s)" in warned[0] and "step_unstable" in warned[0]
        else:
            # the batch runs with the count its stiffest point needs
            assert substeps > 4 and warned == [] and np.all(np.isfinite(tau))


@pytest.mark.parametrize(
    "extra, option",
    [
        (["--T-s", "-0.001"], "--T-s"),
        (["--T-s", "0.5"], "--T-s"),
        (["--shape", "square"], "--shape"),
        (["--i-max", "0"], "--i-max"),
        (["--i-max", "-2"], "--i-max"),
        (["--set", "K_p=-1"], "K_p"),
        (["--set", "Q=1"], "Q"),
        (["--method", "euler", "--T-s", "1e-3"], "--method"),
        (["--t-end", "0"], "--t-end"),
        (["--preset", "squishy"], "--preset"),
        (["--set", "T_s=1e-4,2e-4"], "T_s"),
        (["--set", "T_s=-1"], "--set T_s"),
        (["--set", "T_s=1e-4", "--T-s", "2e-4"], "--T-s"),
        (["--shape", "sine", "--frequency-hz", "0"], "--frequency-hz"),
        (["--tau-c", "-1"], "--tau-c"),
        (["--theta-c", "0.01", "--B-env", "-1"], "--B-env"),
        (["--decimate", "0"], "--decimate"),
        (["--i-max", "5", "--max-substeps", "0"], "--max-substeps"),
        (["--plot", "x.jpg"], "--plot"),
        (["-o", "x.txt"], "--output"),
    ],
)
def test_bad_input_one_line_exit_2_no_file(tmp_path, capsys, extra, option):
    out = tmp_path / "sub" / "x.h5"
    code, cap = _run(["simulate", "--preset", "soft", "--t-end", "0.05", "-o", str(out), *extra], capsys)
    assert code == 2
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtobjax: error:") and option in lines[0], cap.err
    assert list(tmp_path.iterdir()) == []


def test_entry_point(tmp_path):
    out = tmp_path / "e.csv"
    p = subprocess.run(
        [sys.executable, "-m", "rtobjax", "simulate", "--T-s", "-1", "--out", str(out)], capture_output=True, text=True
    )
    assert p.returncode == 2 and "T-s" in p.stderr and not out.exists()
