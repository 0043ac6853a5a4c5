"""The failures that a run's data can cause: one set, which every caller catches alike.

Every refusal of data in the core and in bag/ is a ValueError, so that one clause catches them
all: a parameter (params.ParameterError), a bag (bag's BagError), a sample, an initial estimate
or a covariance the filter refuses, the filter's numerical failure (ekf.FilterError: a division
by zero, a value not finite, an innovation covariance not positive definite), an innovation
beyond the jump gate (ekf.Jump), a record the output-error fit cannot use
(output_error.IdentificationError), numpy's LinAlgError. The rest are ArithmeticError: a truth
that diverges (FloatingPointError), and the division by zero or overflow of a model's Python
arithmetic where no filter step turns it into a FilterError (a truth's or a fit's integration,
the statistics over the runs). Anything else (a TypeError, a KeyError) is a bug, which no
caller catches, so that its traceback shows.

The callers: the CLI's commands (exit 2 with the message, beside OSError and fleet.FleetError),
a bag of ``identify`` or ``batch`` that cannot be fitted (a failed row), a Monte Carlo run (a
failed row, the others going on), the estimator node's filter step (logged, the filter reset)
and a node that cannot start (exit 2).
"""

from __future__ import annotations

FAILURES: tuple[type[Exception], ...] = (ValueError, ArithmeticError)
