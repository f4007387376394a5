"""Excitation signals: shapes, purity, spectra (FFT), crest factor, m-sequence properties, errors."""
import numpy as np
import pytest

from estimators.excitation import PRBS, ExpSine, MultiSine, NoExcitation, get_excitation

ALL = [
    lambda: ExpSine(dim=2, amplitude=2.0),
    lambda: MultiSine(dim=4, amplitude=0.05, f_min=0.1, f_max=2.0, period=10.0),
    lambda: PRBS(dim=2, amplitude=3.0, clock_period=0.1, order=7),
    lambda: NoExcitation(dim=4),
]


@pytest.mark.parametrize("make", ALL)
def test_shapes_and_vectorisation(make):
    sig = make()
    assert sig(1.3).shape == (sig.dim,)
    t = np.random.default_rng(0).uniform(0, 50, size=(3, 5))
    out = sig(t)
    assert out.shape == (3, 5, sig.dim)
    loop = np.array([[sig(t[i, j]) for j in range(5)] for i in range(3)])
    np.testing.assert_allclose(out, loop, rtol=0, atol=1e-12)  # a pure function of time, element by element


@pytest.mark.parametrize("make", ALL[:3])
def test_reset_is_seeded(make):
    a, b, c = make(), make(), make()
    t = np.linspace(0, 30, 301)
    a.reset(np.random.default_rng(5))
    b.reset(np.random.default_rng(5))
    c.reset(np.random.default_rng(6))
    np.testing.assert_array_equal(a(t), b(t))
    assert not np.allclose(a(t), c(t))
    with pytest.raises(TypeError, match="rng"):
        a.reset(5)


def test_exp_sine_spectrum_and_decay():
    freqs = np.array([0.1, 0.3, 0.7])
    amp = np.array([[1.0, 2.0, 0.5], [0.3, 0.2, 0.1]])
    sig = ExpSine(dim=2, amplitude=amp, frequencies=freqs).reset(np.random.default_rng(1))
    dt, n = 0.05, 2000  # 100 s: whole number of periods of every frequency
    spec = np.abs(np.fft.rfft(sig(np.arange(n) * dt), axis=0)) * 2 / n
    f_axis = np.fft.rfftfreq(n, dt)
    for k, f in enumerate(freqs):
        np.testing.assert_allclose(spec[np.argmin(np.abs(f_axis - f))], amp[:, k], rtol=1e-9)
    spec[[np.argmin(np.abs(f_axis - f)) for f in freqs]] = 0.0
    assert spec.max() < 1e-9  # nothing else
    decaying = ExpSine(dim=2, amplitude=amp, frequencies=freqs, decay=[0.1, 0.2, 0.3])
    t = np.linspace(0, 40, 4001)
    bound = np.exp(-np.outer(t, [0.1, 0.2, 0.3])) @ amp.T
    assert np.all(np.abs(decaying(t)) <= bound + 1e-12)


def test_exp_sine_default_is_persistently_exciting():
    sig = ExpSine(dim=2, amplitude=1.0).reset(np.random.default_rng(2))
    dt = 0.01
    for start in (0.0, 50.0, 500.0):  # non-decaying: the window Gram matrix stays regular
        tau = sig(start + np.arange(500) * dt)  # 5 s window
        lags = np.concatenate([tau[6:], tau[3:-3], tau[:-6]], axis=1)  # order-3 lagged regressor
        assert np.linalg.eigvalsh(lags.T @ lags * dt)[0] > 1e-4


def test_multisine_band_peak_crest_and_orthogonality():
    sig = MultiSine(dim=2, amplitude=[3.0, 5.0], f_min=0.1, f_max=3.0, period=10.0)
    dt, n = 0.005, 2000  # one period
    tau = sig(np.arange(n) * dt)
    np.testing.assert_allclose(np.abs(tau).max(axis=0), [3.0, 5.0], rtol=2e-3)
    spec = np.abs(np.fft.rfft(tau, axis=0))
    f_axis = np.fft.rfftfreq(n, dt)
    outside = (f_axis < 0.1 - 1e-9) | (f_axis > 3.0 + 1e-9)
    assert spec[outside].max() < 1e-9 * spec.max()
    lines = spec > 1e-6 * spec.max()
    assert not np.any(lines[:, 0] & lines[:, 1])  # interleaved harmonics, none shared
    np.testing.assert_array_equal(lines[:, 0] | lines[:, 1], ~outside & (f_axis > 0))  # every line of the band
    assert abs(np.sum(tau[:, 0] * tau[:, 1])) < 1e-9 * np.sum(tau[:, 0] ** 2)  # orthogonal channels
    crest = np.abs(tau).max(axis=0) / np.sqrt(np.mean(tau**2, axis=0))
    np.testing.assert_allclose(crest, sig.crest_factor(), rtol=2e-3)
    assert np.all(crest < 2.1)
    k = np.arange(1, 16)  # the same 15 harmonics with aligned (zero) phases
    aligned = np.sin(2 * np.pi * np.outer(np.arange(n) * dt, 0.1 * (2 * k - 1))).sum(axis=1)
    assert np.all(crest < 0.5 * np.abs(aligned).max() / np.sqrt(np.mean(aligned**2)))
    sig.reset(np.random.default_rng(3))  # a time shift keeps peak and periodicity
    tau2 = sig(np.arange(n) * dt)
    np.testing.assert_allclose(np.abs(tau2).max(axis=0), [3.0, 5.0], rtol=5e-3)
    np.testing.assert_allclose(sig(np.arange(n) * dt + 10.0), tau2, atol=1e-9)


def test_prbs_is_an_m_sequence():
    for order in (3, 4, 5, 6, 7, 9, 10, 11):
        s = PRBS.m_sequence(order)
        n = 2**order - 1
        assert s.size == n and s.sum() == 1.0  # one more +1 than -1
        auto = np.array([s @ np.roll(s, k) for k in range(1, n)])
        np.testing.assert_array_equal(auto, -1.0)  # two-valued autocorrelation
    sig = PRBS(dim=2, amplitude=[1.0, 2.0], clock_period=0.25, order=5)
    t = np.arange(0, 31 * 0.25 * 2, 0.05)
    tau = sig(t)
    np.testing.assert_array_equal(np.unique(np.abs(tau[:, 1])), [2.0])
    np.testing.assert_array_equal(sig(t + 31 * 0.25), tau)  # period (2^n - 1) clock periods
    bits = np.floor(t / 0.25 + 1e-9)
    for b in np.unique(bits):  # held over each clock period
        assert np.unique(tau[bits == b, 0]).size == 1


def test_none_and_factory():
    assert np.all(get_excitation("none", dim=4)(np.arange(3.0)) == 0.0)
    assert isinstance(get_excitation("exp_sine", dim=2), ExpSine)
    assert isinstance(get_excitation("multisine", dim=4, amplitude=0.1), MultiSine)
    assert isinstance(get_excitation("prbs", dim=2, order=9), PRBS)
    with pytest.raises(ValueError, match="name"):
        get_excitation("chirp")
    with pytest.raises(TypeError):
        get_excitation("prbs", bandwidth=3.0)


@pytest.mark.parametrize(
    "make, word",
    [
        (lambda: ExpSine(amplitude=-1.0), "amplitude"),
        (lambda: ExpSine(amplitude=np.ones(3)), "amplitude"),
        (lambda: ExpSine(frequencies=[0.0, 1.0]), "frequencies"),
        (lambda: ExpSine(decay=-0.1), "decay"),
        (lambda: ExpSine(dim=0), "dim"),
        (lambda: MultiSine(f_min=2.0, f_max=1.0), "f_max"),
        (lambda: MultiSine(f_min=0.0), "f_min"),
        (lambda: MultiSine(period=np.inf), "period"),
        (lambda: MultiSine(dim=4, f_min=1.0, f_max=1.1, period=10.0), "harmonics"),
        (lambda: MultiSine(amplitude=np.nan), "amplitude"),
        (lambda: PRBS(clock_period=0.0), "clock_period"),
        (lambda: PRBS(order=8), "order"),
        (lambda: PRBS(amplitude=[1.0, 2.0, 3.0]), "amplitude"),
    ],
)
def test_invalid_arguments_name_the_argument(make, word):
    with pytest.raises(ValueError, match=word):
        make()


def test_non_finite_time_rejected():
    with pytest.raises(ValueError, match="`t`"):
        ExpSine()(np.array([0.0, np.nan]))


def test_multisine_grid_recurrence_matches_the_closed_form():
    """The tabulated (rotation) evaluation equals sum_l a_l sin(w_l (t + shift) + phi_l) on any grid."""
    sig = MultiSine(dim=2, amplitude=[3.0, 2.0], f_min=0.1, f_max=3.0, period=10.0).reset(np.random.default_rng(4))
    rng = np.random.default_rng(5)
    for t in ((5000 + np.arange(1000)) * 0.01, np.sort(rng.uniform(0.0, 200.0, 300)), np.array([7.3])):
        expected = np.zeros((t.size, 2))
        for j, (freqs, phases) in enumerate(zip(sig.frequencies, sig.phases)):
            lines = np.sin(2 * np.pi * np.outer(t + sig.shifts[j], freqs) + phases)
            expected[:, j] = sig.amplitude[j] * lines.sum(axis=1) / sig._unit_peak[j]
        np.testing.assert_allclose(sig(t), expected, atol=1e-11, rtol=0)
