"""Our TPE's Parzen estimator against Optuna 5.1's own (`optuna.samplers._tpe.parzen_estimator`,
with TPESampler's default parameters): the same observations give the same log densities, for
float, log-float, stepped float, int, log-int and categorical dimensions, with few and with many
(> 25, the weight ramp) observations. This pins the kernel placement, bandwidths, magic clip,
prior and weights to Optuna's."""

import json
import os
import pathlib
import subprocess

import numpy as np
import pytest
from optuna.distributions import (
    CategoricalDistribution,
    FloatDistribution,
    IntDistribution,
    distribution_to_json,
)
from optuna.samplers._tpe.parzen_estimator import _ParzenEstimator, _ParzenEstimatorParameters
from optuna.samplers._tpe.sampler import default_weights

ROOT = pathlib.Path(__file__).resolve().parents[2]


def tuner_binary():
    path = os.environ.get("NPID_TUNER") or str(ROOT / "target" / "debug" / "npid-tuner")
    if not os.path.exists(path):
        pytest.fail(f"npid-tuner not built at {path}")
    return path


SPACE = {
    "f": FloatDistribution(-2.0, 3.0),
    "flog": FloatDistribution(1e-3, 10.0, log=True),
    "fstep": FloatDistribution(0.0, 1.0, step=0.125),
    "i": IntDistribution(-3, 7),
    "ilog": IntDistribution(1, 64, log=True),
    "istep": IntDistribution(2, 20, step=3),
    "c": CategoricalDistribution(["a", 2, True]),
}


def grid(d):
    if isinstance(d, IntDistribution):
        return [float(v) for v in range(d.low, d.high + 1, d.step)]
    k = round((d.high - d.low) / d.step)
    return [d.low + d.step * i for i in range(k + 1)]


def draw_column(rng, d, n, distinct):
    """n observations of one dimension; `distinct`: no repeated values on a grid."""
    if isinstance(d, CategoricalDistribution):
        return [float(x) for x in rng.integers(len(d.choices), size=n)]
    if isinstance(d, IntDistribution) or d.step is not None:
        g = grid(d)
        return [float(x) for x in rng.choice(g, size=n, replace=not distinct)]
    if d.log:
        return [float(x) for x in np.exp(rng.uniform(np.log(d.low), np.log(d.high), size=n))]
    return [float(x) for x in rng.uniform(d.low, d.high, size=n)]


def compare(names, n_obs, seed, distinct):
    rng = np.random.default_rng(seed)
    space = {k: SPACE[k] for k in names}
    cols = [draw_column(rng, space[k], n_obs, distinct) for k in names]
    obs = [[c[i] for c in cols] for i in range(n_obs)]
    pcols = [draw_column(rng, space[k], 30, False) for k in names]
    points = [[c[i] for c in pcols] for i in range(30)]
    params = _ParzenEstimatorParameters(
        prior_weight=1.0, consider_magic_clip=True, consider_endpoints=False,
        weights=default_weights, multivariate=True,
    )
    pe = _ParzenEstimator({k: np.asarray(c, dtype=float) for k, c in zip(names, cols)}, space, params)
    want = pe.log_pdf({k: np.asarray(c, dtype=float) for k, c in zip(names, pcols)})
    request = {
        "space": [[k, distribution_to_json(space[k])] for k in names],
        "observations": obs,
        "points": points,
    }
    r = subprocess.run(
        [tuner_binary(), "parzen-log-pdf"], input=json.dumps(request),
        capture_output=True, text=True, check=True,
    )
    got = np.asarray(json.loads(r.stdout))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


# Joint densities over every kind of dimension. Observations on a grid are kept distinct here:
# with tied values, which of the tied kernels gets which bandwidth follows numpy's unstable,
# CPU-dependent argsort, so the joint density is not reproducible across machines even in
# Optuna itself.
@pytest.mark.parametrize("n_obs", [0, 1, 2, 5, 7])
def test_joint_log_pdf_matches_optuna(n_obs):
    compare(list(SPACE), n_obs, n_obs, distinct=True)


# Many observations (the weight ramp starts above 25) on continuous and categorical dimensions.
@pytest.mark.parametrize("n_obs", [26, 40, 80])
def test_joint_log_pdf_with_weight_ramp_matches_optuna(n_obs):
    compare(["f", "flog", "c"], n_obs, n_obs, distinct=False)


# Each dimension alone, ties allowed: in one dimension with equal weights (fewer than 26
# observations) tied kernels are interchangeable.
@pytest.mark.parametrize("name", list(SPACE))
@pytest.mark.parametrize("n_obs", [3, 20])
def test_marginal_log_pdf_matches_optuna(name, n_obs):
    compare([name], n_obs, n_obs + 100, distinct=False)
