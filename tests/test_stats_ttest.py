"""The stage's paired t-test gives pingouin's numbers to the last bit (pingouin is the reference:
the stage drops only the power and Bayes factor it never reads)."""

import numpy as np
import pytest

from pipeline.stats.ttest import paired_ttest


@pytest.mark.parametrize("seed", range(20))
def test_paired_ttest_is_pingouin(seed):
    pg = pytest.importorskip("pingouin")
    rng = np.random.default_rng(seed)
    n = 3 + seed % 9
    x = rng.normal(10, 2, size=n)
    y = x + rng.normal(0.5, 1, size=n)
    ref = pg.ttest(x, y, paired=True, confidence=0.95)
    got = paired_ttest(x, y, confidence=0.95)
    for ours, theirs in (("T", "T"), ("dof", "dof"), ("p_val", "p_val"), ("cohen_d", "cohen_d")):
        assert np.float64(got[ours]).tobytes() == np.float64(ref[theirs].iloc[0]).tobytes()
    assert np.asarray(got["ci"], float).tobytes() == \
        np.asarray(ref["CI95"].iloc[0], float).tobytes()
