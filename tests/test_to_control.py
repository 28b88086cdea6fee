"""rtobjax.to_control against the loop's own state space and frequency group."""

import subprocess
import sys

import numpy as np
import pytest

import rtobjax

control = pytest.importorskip("control")


@pytest.mark.parametrize("name", ["rigid", pytest.param("two_inertia", marks=pytest.mark.slow)])
def test_systems_have_the_loop_names_and_close_to_the_loop(name):
    loop = rtobjax.get_loop(name)
    p = loop.params("soft", K_p=400.0)
    T, L = rtobjax.to_control(loop, p)
    assert T.input_labels == ["tau_cmd"] and T.output_labels == list(loop.signals)
    assert T.state_labels == list(loop.states) == L.state_labels
    # unity negative feedback of L is the closed loop: same poles as T
    closed = control.feedback(L, 1)
    assert np.allclose(np.sort_complex(closed.poles()), np.sort_complex(T.poles()), rtol=1e-9)
    assert np.allclose(np.sort_complex(T.poles()), np.sort_complex(np.asarray(rtobjax.poles(p, loop))), rtol=1e-9)


@pytest.mark.heavy
def test_margins_through_python_control_match_the_frequency_group():
    p = rtobjax.RIGID.params("soft", K_p=400.0)
    T, L = rtobjax.to_control("rigid", p)
    gm, pm, sm, wpc, wgc, wms = control.stability_margins(L)
    f = rtobjax.frequency(p)
    assert 20 * np.log10(gm) == pytest.approx(float(f["gain_margin"]), rel=1e-8)
    assert pm == pytest.approx(float(f["phase_margin"]), rel=1e-8)
    bw = control.bandwidth(T["tau_env", "tau_cmd"])
    assert bw == pytest.approx(float(f["force_bandwidth"]), rel=1e-8)


def test_bad_input_and_missing_extra():
    with pytest.raises(rtobjax.InputError, match="one point"):
        rtobjax.to_control("rigid", rtobjax.RIGID.params(K_p=np.array([1.0, 2.0])))
    # without python-control: one clear message naming the extra
    code = (
        "import sys; sys.modules['control'] = None\n"
        "import rtobjax\n"
        "try:\n    rtobjax.to_control('rigid', rtobjax.RIGID.params())\n"
        "except ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "pip install 'rtobjax[control]'" in out
