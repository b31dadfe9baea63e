import numpy as np

from fluorotrack.simulate.formation import FormationSettings, form_image, window_for


def test_bone_is_dark_and_noise_is_poisson():
    settings = FormationSettings(photons=1e4, blur_mm=0.0)
    line = np.full((200, 200), 2.0)
    line[:, 100:] = 3.0  # denser half
    window = (1.0, 4.0)
    img = form_image(line, settings=settings, pitch_mm=0.32, window=window,
                     rng=np.random.default_rng(0))
    assert img.dtype == np.uint16
    assert img[:, :100].mean() > img[:, 100:].mean()
    # grey = (hi - L) / (hi - lo); the log of Poisson counts has sd ~ 1/sqrt(n)
    expected_sd = 1.0 / np.sqrt(1e4 * np.exp(-2.0)) / 3.0 * 65535
    assert abs(img[:, :100].std() / expected_sd - 1.0) < 0.1
    assert abs(img[:, :100].mean() - (4.0 - 2.0) / 3.0 * 65535) < 200


def test_blur_and_window():
    settings = FormationSettings(photons=1e9, blur_mm=0.64)
    line = np.zeros((50, 50))
    line[:, 25:] = 1.0
    img = form_image(line, settings=settings, pitch_mm=0.32, window=(0.0, 1.0),
                     rng=np.random.default_rng(0)).astype(float)
    row = img[25]
    assert row[0] > 65000 and row[-1] < 500
    assert 0 < np.count_nonzero((row > 5000) & (row < 60000)) < 10  # a 2-pixel sigma edge
    lo, hi = window_for(np.concatenate([np.zeros(100), np.linspace(1, 3, 1000)]), settings)
    assert 0.7 < lo < 1.05 and 3.0 < hi < 3.3
