"""Shared fixtures of the core tests (test_core_*.py): the repo's params files and the paper runs.

No rclpy here: the estimation core is plain numpy. The expensive runs (Table 2, Table 3, the
1976-atmosphere check) are computed once per session and shared; tests must not mutate them.
"""

from pathlib import Path

import pytest

CONFIG = Path(__file__).resolve().parents[1] / "config"
CASE_FILE = CONFIG / "table1.yaml"
ESTIMATOR_FILE = CONFIG / "estimator.yaml"
PAPER_FILE = CONFIG / "paper.yaml"


@pytest.fixture(scope="session")
def loaded():
    """(case, estimator config, (groups, table-3 CN_alpha values)) from the three params files:
    the paper's form of the filter and its noise-free A (config/paper.yaml)."""
    from reentry_estimator.core import paper

    return paper.load(str(CASE_FILE), str(ESTIMATOR_FILE), str(PAPER_FILE))


@pytest.fixture(scope="session")
def case(loaded):
    return loaded[0]


@pytest.fixture(scope="session")
def flight_case():
    """The Table 1 case as users get it (config/table1.yaml: accelerometer noise included)."""
    from reentry_estimator.core.case import read_case
    from reentry_estimator.core.params import load_params

    return read_case(load_params(str(CASE_FILE)))


@pytest.fixture(scope="session")
def flight_cfg():
    """The estimator as users get it: the flight form of config/estimator.yaml."""
    from reentry_estimator.core.case import read_estimator
    from reentry_estimator.core.params import load_params

    return read_estimator(load_params(str(CASE_FILE), str(ESTIMATOR_FILE)))


@pytest.fixture(scope="session")
def cfg(loaded):
    return loaded[1]


@pytest.fixture(scope="session")
def groups(loaded):
    return loaded[2][0]


@pytest.fixture(scope="session")
def cn_alphas(loaded):
    return loaded[2][1]


@pytest.fixture(scope="session")
def table2(case, cfg, groups):
    from reentry_estimator.core import paper

    return paper.run_table2(case, cfg, groups)


@pytest.fixture(scope="session")
def table3(case, cfg, cn_alphas):
    from reentry_estimator.core import paper

    return paper.run_table3(case, cfg, cn_alphas)


@pytest.fixture(scope="session")
def atmosphere_check(case, cfg):
    from reentry_estimator.core import paper

    return paper.run_atmosphere_check(case, cfg)


def central_jacobian(fun, x, steps):
    """Central finite-difference Jacobian of fun (list -> sequence) at x, one step per component."""
    import numpy as np

    x = [float(v) for v in x]
    columns = []
    for j, h in enumerate(steps):
        xp, xm = list(x), list(x)
        xp[j] += h
        xm[j] -= h
        columns.append((np.asarray(fun(xp), dtype=float) - np.asarray(fun(xm), dtype=float)) / (xp[j] - xm[j]))
    return np.array(columns).T


def column_relative_error(J, J_fd):
    """Largest |J - J_fd| of each column over that column's scale (max |entry| of either)."""
    import numpy as np

    scale = np.maximum(np.abs(J).max(axis=0), np.abs(J_fd).max(axis=0))
    err = np.abs(J - J_fd).max(axis=0)
    return np.where(scale > 0, err / np.where(scale > 0, scale, 1.0), err)
