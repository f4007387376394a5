"""References: closed-form prefilter against a step-by-step exact discretisation; names; errors."""
import numpy as np
import pytest

from f16_env.references import REFERENCE_NAMES, ReferenceTable, TabulatedSignal, make_reference


def simulate_prefilter(levels, dt, bandwidth):
    decay = np.exp(-bandwidth * dt)
    out, y = [], 0.0
    for level in levels:
        out.append(y)
        y = decay * y + (1 - decay) * level  # exact for a level held over the step
    return np.array(out)


@pytest.mark.parametrize("name", ["square", "step", "doublet", "random"])
def test_prefiltered_references_match_exact_discretisation(name):
    ref = make_reference(name)
    ref.reset(np.random.default_rng(0))
    t = np.arange(0, 60, 0.01)
    expected = simulate_prefilter(ref.level(t), 0.01, 30.0)
    np.testing.assert_allclose(ref(t)[:, 1], expected, atol=1e-12)
    assert np.all(ref(t)[:, [0, 2, 3]] == 0)


def test_square_wave_is_the_seeds():
    ref = make_reference("square")
    t = np.array([4.9, 9.9, 14.9])
    np.testing.assert_allclose(ref(t)[:, 1], [1, -1, 1], atol=1e-12)


def test_sine_and_constant_and_callable():
    np.testing.assert_allclose(make_reference("sine", amplitude=0.3, frequency=0.25)(1.0)[1], 0.3)
    np.testing.assert_array_equal(make_reference("constant", value=[0, 0.2, 0, 0])(np.zeros(3))[:, 1], [0.2] * 3)
    ref = make_reference(lambda t: [0, np.sin(t), 0, 0])
    np.testing.assert_allclose(ref(np.array([0.5, 1.0]))[:, 1], np.sin([0.5, 1.0]))


def test_random_reference_draws_from_the_given_generator():
    ref = make_reference("random")
    ref.reset(np.random.default_rng(1))
    a = ref(np.arange(0, 50, 0.5))
    ref.reset(np.random.default_rng(1))
    np.testing.assert_array_equal(a, ref(np.arange(0, 50, 0.5)))
    ref.reset(np.random.default_rng(2))
    assert not np.array_equal(a, ref(np.arange(0, 50, 0.5)))


def test_table_matches_direct_evaluation_across_chunks():
    ref = make_reference("square")
    table = ReferenceTable(ref, 0.01, np.array([1, 3, 10, 10.0]), chunk=64)
    for k in [0, 63, 64, 500, 501, 2000]:
        np.testing.assert_allclose(table.at(k), ref(k * 0.01), atol=1e-14)


@pytest.mark.parametrize("name", ["square", "doublet", "random", "sine"])
def test_table_values_do_not_depend_on_the_chunk(name):
    # the default chunk is short (the cost of a chunk lands on one step); the values are the same bits
    tables = []
    for chunk in (100, 1000, 37):
        ref = make_reference(name)
        ref.reset(np.random.default_rng(4))
        tables.append(ReferenceTable(ref, 0.01, np.array([1, 3, 10, 10.0]), chunk=chunk))
    for k in range(0, 3000, 7):
        a = tables[0].at(k)
        for t in tables[1:]:
            np.testing.assert_array_equal(a, t.at(k))


def test_prefilled_table_is_the_lazy_one():
    # an episode tabulated at reset (CLOEWrapper's excitation) reads the same bits as chunk by chunk
    from estimators.excitation import get_excitation

    signal = get_excitation("multisine", dim=2, amplitude=3.0).reset(np.random.default_rng(1))
    lazy, prefilled = TabulatedSignal(signal, 0.01), TabulatedSignal(signal, 0.01)
    prefilled.prefill(2501)
    assert len(prefilled._values) == 3000  # whole chunks
    for k in range(4500):  # step by step, as the wrapper reads it, past the prefilled steps too
        np.testing.assert_array_equal(lazy.at(k), prefilled.at(k))


def test_errors():
    assert set(REFERENCE_NAMES) == {"square", "sine", "step", "doublet", "random", "constant"}
    with pytest.raises(ValueError, match="`reference` must be one of"):
        make_reference("triangle")
    with pytest.raises(ValueError, match="finite 4-vector"):
        make_reference(lambda t: [0, 1])(0.0)
    with pytest.raises(ValueError, match="`value`"):
        make_reference("constant", value=[1, 2])
    with pytest.raises(ValueError, match="`bandwidth`"):
        make_reference("step", bandwidth=-3)


@pytest.mark.parametrize("name", ["square", "random", "sine"])
def test_reference_batch_equals_one_table_per_row(name):
    from f16_env.config import ReferenceFactory
    from f16_env.references import ReferenceBatch

    envelope = np.array([1, 3, 10, 10.0])
    factory = ReferenceFactory(name, {})
    batch = ReferenceBatch(factory, 3, 0.01, envelope, chunk=64, max_table_bytes=0)
    assert batch.per_row == (name == "random") and (not batch.per_row or batch.chunk_rows == 64)
    tables = [ReferenceTable(factory(), 0.01, envelope, chunk=64) for _ in range(3)]
    rng_batch, rng_tables = np.random.default_rng(0), np.random.default_rng(0)
    steps = np.array([0, 10, 200])
    out = np.zeros((3, 4))
    for k in range(300):
        if k in (100, 170):  # rows restart their clocks and references, in row order
            steps[[0, 2]] = 0
            batch.reset_rows(np.array([0, 2]), rng_batch)
            for i in (0, 2):
                tables[i].reset(rng_tables)
        batch.at(steps, out=out)
        for i, table in enumerate(tables):
            np.testing.assert_array_equal(out[i], table.at(int(steps[i])))
        steps += 1


def test_reference_batch_outside_the_envelope_raises():
    from f16_env.config import ReferenceFactory
    from f16_env.references import ReferenceBatch

    batch = ReferenceBatch(ReferenceFactory("step", {"amplitude": 2.0}), 2, 0.01, np.array([1, 1, 10, 10.0]))
    with pytest.raises(ValueError, match="leaves the safe envelope"):
        batch.at(np.array([0, 500]), out=np.zeros((2, 4)))
