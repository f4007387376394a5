"""The per-aircraft counter-based generator measured by ``f16-cloe bench noise-draws``."""

import numpy as np
import pytest
from scipy import stats

from benchmarks import bench_noise_draws as bench

U = np.uint64

# Known-answer vectors of Philox4x32-10 from Random123's kat_vectors (counter words, key words, output).
KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0), (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
]


@pytest.mark.parametrize("counter, key, expected", KAT)
def test_philox_matches_the_known_answers(counter, key, expected):
    words = bench.philox4x32(*(U(c) for c in counter), *(U(k) for k in key))
    assert tuple(int(w) for w in words) == expected


def test_rows_are_independent_of_threads_and_standard_normal():
    n, draws = 256, 40
    keys = np.random.default_rng(0).integers(0, 2**32, (n, 2), dtype=np.uint64)
    serial, parallel = np.empty((draws, n, 4)), np.empty((draws, n, 4))
    counters_s, counters_p = np.zeros(n, dtype=np.uint64), np.zeros(n, dtype=np.uint64)
    for t in range(draws):
        bench.standard_normal_rows(keys, counters_s, serial[t], parallel=False)
        bench.standard_normal_rows(keys, counters_p, parallel[t], parallel=True)
    np.testing.assert_array_equal(serial, parallel)
    assert (counters_s == draws).all()
    values = serial.ravel()
    assert stats.kstest(values, "norm").pvalue > 1e-3
    # Neighbouring aircraft and successive steps of one aircraft are uncorrelated.
    assert abs(np.corrcoef(serial[:, 0, 0], serial[:, 1, 0])[0, 1]) < 0.5
    assert abs(np.corrcoef(serial[:-1, :, 0].ravel(), serial[1:, :, 0].ravel())[0, 1]) < 0.05


def test_the_benchmark_runs_and_the_compiled_generator_loop_draws_numpys_numbers(tmp_path, capsys):
    assert bench.main(["--sizes", "16", "--repeats", "1", "--calls", "5", "--out", str(tmp_path / "noise")]) == 0
    assert "draws NumPy's numbers: True" in capsys.readouterr().out
    assert (tmp_path / "noise.json").exists()


@pytest.mark.parametrize("argv", [["--sizes", "0"], ["--repeats", "0"], ["--calls", "0"]])
def test_bad_arguments_are_named(argv, capsys):
    with pytest.raises(SystemExit):
        bench.main(argv)
    assert "--sizes, --repeats and --calls" in capsys.readouterr().err
