"""The real MEMS data sets in ../shared/realdata fit with sensible residuals (no reference).

Raw counts (QMC5883L) and microtesla (cave-survey instruments) fitted against the nominal
local field of 50 uT; the residuals measure how spherical the calibrated readings are.
"""

from __future__ import annotations

import glob
import os

import numpy as np
from numpy.testing import assert_allclose
import pytest

from magcal_node.calibration import fit
from magcal_node.ingest import load_samples


@pytest.mark.parametrize('name, max_ppm', [('filtered', 3.0e4), ('noisy', 6.5e4)])
def test_qmc5883l_counts(realdata, name, max_ppm):
    data = load_samples(os.path.join(realdata, 'qmc5883l_handheld', f'{name}.csv'), 'counts')
    result = fit(data, field='50uT')
    assert result.success, result.message
    assert result.units == 'counts' and result.parameter_units[0] == 'T/count'
    ppm = 1e6 * result.residual_rms / 50e-6
    assert ppm < max_ppm
    # the residual is the sensor's noise: it matches the scatter of the static first 60 s
    static = data.time < 60.0
    calibrated = result.calibrate(data.raw)
    static_scatter = np.std(np.linalg.norm(calibrated[static], axis=1))
    assert 0.5 < result.residual_rms / static_scatter < 2.0
    assert_allclose(result.residual_rms, result.noise_floor, rtol=0.05)
    assert result.coverage > 0.9
    # the dense static cluster does not pull the fit: without it the field-equivalent offset
    # moves by less than a fifth of the residual rms
    moving = fit(type(data)(data.raw[~static], units='counts'), field='50uT')
    offset_shift = result.matrix @ (result.offset - moving.offset)
    assert np.all(np.abs(offset_shift) < 0.2 * result.residual_rms)


def test_cave_survey_24_shots(realdata):
    files = sorted(glob.glob(os.path.join(realdata, 'cave_survey_24shot', '*.csv')))
    assert len(files) == 9
    for path in files:
        data = load_samples(path, 'uT')
        assert data.n_samples == 24
        result = fit(data, field='50uT')
        assert result.success, (path, result.message)
        assert len(result.parameter_names) == 9
        assert 1e6 * result.residual_rms / 50e-6 < 6000, path
        assert_allclose(np.median(np.linalg.norm(result.calibrate(data.raw), axis=1)), 50e-6,
                        rtol=0.01)


def test_a_robust_fit_converges_on_every_leave_one_out_fold_of_cave_hj2(realdata):
    # fold 5 ran out of iterations in the Huber IRLS while the plain fit took 2 iterations
    data = load_samples(os.path.join(realdata, 'cave_survey_24shot', 'hj2.csv'), 'uT')
    for k in range(data.n_samples):
        fold = data.subset(np.arange(data.n_samples) != k)
        plain = fit(fold, field='50uT', robust=False)
        robust = fit(fold, field='50uT', robust=True)
        assert plain.success, (k, plain.message)
        assert robust.success, (k, robust.message)
