import numpy as np

from pggbench.normalizer import Normalizer


def test_statistics_match_numpy_over_chunks():
    rng = np.random.default_rng(0)
    data = rng.normal([1.0, -3.0, 0.0], [2.0, 0.5, 0.001], size=(5000, 3))
    normalizer = Normalizer(3, eps=0.01, clip=5.0)
    for chunk in np.array_split(data, 7):
        normalizer.update(chunk)
    np.testing.assert_allclose(normalizer.mean, data.mean(axis=0), rtol=1e-5, atol=1e-6)
    # the third std (0.001) is floored at eps
    np.testing.assert_allclose(
        normalizer.std, [data[:, 0].std(), data[:, 1].std(), 0.01], rtol=1e-4
    )


def test_normalize_scales_and_clips():
    normalizer = Normalizer(1, eps=0.01, clip=5.0)
    normalizer.update(np.array([[0.0], [2.0]]))  # mean 1, std 1
    np.testing.assert_allclose(
        normalizer.normalize(np.array([[1.0], [3.0], [100.0], [-100.0]])),
        [[0.0], [2.0], [5.0], [-5.0]],
    )


def test_state_round_trip():
    a = Normalizer(2)
    a.update(np.random.default_rng(1).normal(size=(100, 2)))
    b = Normalizer(2)
    b.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.std, b.std)


def test_normalize_in_place_equals_the_allocating_form():
    normalizer = Normalizer(3)
    rng = np.random.default_rng(2)
    normalizer.update(rng.normal(2.0, 3.0, (40, 3)))
    x = rng.normal(0.0, 20.0, (5, 3)).astype(np.float32)
    expected = normalizer.normalize(x)
    buffer = x.copy()
    assert normalizer.normalize(buffer, out=buffer) is buffer
    np.testing.assert_array_equal(buffer, expected)
