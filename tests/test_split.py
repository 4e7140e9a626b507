"""``[fixed_point] scaling = "split"`` (issue 12): the innovation form with
the model part and the gain part of each row scaled separately
(quantize.split_tables, pd_fixed.h "Innovation form").

One module fixture: the shipped fuser example at 16-bit coefficients, delta
realization, DC-preserving rounding (the configuration that meets issue 12's
exact-plant, noise and DC lines; ~10 s CPU with its certificate)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pydesign.core import fixedpoint, pipeline, quantize, reference
from pydesign.errors import DesignError

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "fuser.toml"


@pytest.fixture(scope="module")
def split_dc():
    return pipeline.build(EXAMPLE, coef_bits=16, realization="delta", rounding="dc", scaling="split")


def _random_run(q, model, N=3000, seed=3):
    """In-range integer inputs with mode switches (API formats)."""
    rng = np.random.default_rng(seed)
    lo, hi = quantize.input_box(model)
    m = q.n_heaters
    modes = np.repeat(rng.integers(0, q.n_modes, N // 50 + 1), 50)[:N]
    u = np.stack([rng.uniform(lo[j], hi[j], N) for j in range(m)], axis=1)
    ui = np.stack([fixedpoint.to_fixed_array(u[:, j], int(q.f_u[j])) for j in range(m)], axis=1)
    if q.ambient_runtime:
        ui = np.column_stack([ui, fixedpoint.to_fixed_array(rng.uniform(lo[m + 1], hi[m + 1], N), q.f_T)])
    y = fixedpoint.to_fixed_array(rng.uniform(lo[m], hi[m], N), q.f_T)
    return int(y[0]), modes, ui, y


def test_split_tables_shape_and_exponents(split_dc):
    q = split_dc.quantized
    M, n, nv = q.coef.shape
    m = q.n_heaters
    assert q.nu_state == int(np.flatnonzero(split_dc.sampled.C[0])[0])
    assert q.split_coef.shape == (M, n, nv) and q.split_exp.shape == (n, nv)
    lo, hi = fixedpoint.int_range(q.coef_width)
    assert lo <= q.split_coef.min() and q.split_coef.max() <= hi
    # exponents only on the innovation's column, within 0..16 for 16-bit mantissas
    assert np.all(q.split_exp[:, [j for j in range(nv) if j != n + m]] == 0)
    assert 0 <= q.split_exp.min() and q.split_exp.max() <= 16
    assert q.split_exp.max() > 0          # the fuser's pressure / surface rows need one
    assert int(q.f_x[q.nu_state]) <= q.f_T


def test_split_equivalent_table_is_the_innovation_form(split_dc):
    """``coef`` (the table certify and errbound use) gives the same integers
    as the innovation form itself while the innovation does not clamp."""
    q = split_dc.quantized
    y0, modes, u, y = _random_run(q, split_dc.model)
    a = reference.run_fixed(q, y0, modes, u, y)
    b = reference.run_fixed(dataclasses.replace(q, nu_state=-1, split_coef=None, split_exp=None), y0, modes, u, y)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.est, b.est) and a.sat_count == b.sat_count


def test_innovation_mirror():
    lo, hi = fixedpoint.int_range(32)
    assert fixedpoint.innovation(5, 3, 0) == (2, False)
    assert fixedpoint.innovation(hi, -1, 0) == (hi, True)
    assert fixedpoint.innovation(lo, 1, 3) == (lo, True)
    assert fixedpoint.innovation(-7, -2, 2) == (1, False)


def test_split_meets_issue12_lines(split_dc):
    """Exact-plant max <= 0.02 degC, noise gain <= 1.1x the float design's,
    DC mismatch below 1 LSB in every mode, exact certificate, certified bound
    within 4x of the adversarial maximum (the certified <= 0.1 degC line
    depends on the switched bound: README, issue 12)."""
    from pydesign.studies import sweep

    r = split_dc
    q, c = r.quantized, r.certificate
    m = q.n_heaters
    assert c.certified and c.rho2_exact is not None
    assert c.estimate_error_bound <= 4 * c.adversarial_error
    assert sweep.exact_plant_error(r) <= 0.02
    ng = sweep.noise_gain_per_mode(q.F_hat, q.G_hat[:, :, m], q.estimate_index) / \
        sweep.noise_gain_per_mode(q.F, q.G[:, :, m], q.estimate_index)
    assert ng.max() <= 1.1
    assert quantize.dc_error_lsb(q, *quantize.input_box(r.model)).max() < 1.0


def test_split_c_is_bit_exact(split_dc, tmp_path):
    from pydesign.codegen import emit
    from pydesign.verify.check import check

    out = emit.write(split_dc, tmp_path / "out")
    src = (out / "fuser_obs.c").read_text()
    assert "pd_innov(" in src and "pd_mac_exp(" in src
    rep = check(out, n_random=20000)
    assert rep.mismatches == 0 and rep.steps >= 20000


def test_split_needs_a_sensor_that_reads_one_state():
    assert quantize.sensor_state(np.array([[0.0, 1.0, 0.0]])) == 1
    for C in ([[0.5, 0.5]], [[0.0, 0.98]], [[1.0, 0.0], [0.0, 1.0]]):
        with pytest.raises(DesignError):
            quantize.sensor_state(np.array(C))


@pytest.mark.slow
def test_split_m4_cost_within_10_percent_of_row(split_dc, tmp_path):
    """Issue 12: the step's Cortex-M4 instruction count (in range and the
    worst case over the saturating path) grows by at most 10 % over the
    same design with one shift per row, and the PIL build is bit-exact."""
    from pydesign.codegen import emit
    from pydesign.verify import target
    from pydesign.verify.target.target_report import report

    if target.toolchain_missing() or target.emulator_missing():
        pytest.skip(str(target.toolchain_missing() or target.emulator_missing()))
    row = pipeline.build(EXAMPLE, coef_bits=16, realization="delta", rounding="dc")

    def worst(res, name):
        out = emit.write(res, tmp_path / name)
        lines = report(out, "cortex-m4", work_dir=tmp_path / (name + "_w"), pil_steps=500)
        assert any(ln.startswith("pil check") and "PASS" in ln for ln in lines), lines
        w = [ln for ln in lines if ln.startswith("worst case")][0]
        inr = [ln for ln in lines if ln.startswith("step cost")][0]
        return int(inr.split(":")[1].split("..")[1].split()[0]), int(w.split(":")[1].split()[0])

    s_in, s_worst = worst(split_dc, "split")
    r_in, r_worst = worst(row, "row")
    assert s_in <= 1.1 * r_in and s_worst <= 1.1 * r_worst, (s_in, s_worst, r_in, r_worst)
