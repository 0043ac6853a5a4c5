"""The output-error fit's standard plot: each measured output against the model's, the residuals below.

Built on :class:`matplotlib.figure.Figure` directly, as plot.py is (no pyplot state).
"""

from matplotlib.figure import Figure
from matplotlib.gridspec import GridSpec

UNITS = {
    "u": "m/s",
    "v": "m/s",
    "w": "m/s",
    "p": "rad/s",
    "q": "rad/s",
    "r": "rad/s",
    "a_x": "m/s^2",
    "a_y": "m/s^2",
    "a_z": "m/s^2",
    "phi": "rad",
    "theta": "rad",
}
COLUMNS = 3  # outputs side by side: u v w, p q r, a_x a_y a_z, phi theta


def plot_fit(fit, path, title, method="output error", residuals="residual"):
    """Write ``fit`` (core/output_error.Fit, or filter_error's) as a PNG at ``path``: per output,
    measured (dots) and model (line: filter error's one-step predictions), and under it the
    residual (filter error's innovation), with its RMS."""
    m = len(fit.outputs)
    rows = -(-m // COLUMNS)
    fig = Figure(figsize=(4.2 * COLUMNS, 3.4 * rows), layout="constrained")
    grid = GridSpec(2 * rows, COLUMNS, figure=fig, height_ratios=[2, 1] * rows)
    t, z, y, v, rms = fit.t, fit.measured, fit.predicted, fit.residuals, fit.rms
    for j, name in enumerate(fit.outputs):
        row, col = 2 * (j // COLUMNS), j % COLUMNS
        top = fig.add_subplot(grid[row, col])
        top.plot(t, z[:, j], ".", ms=2.5, color="tab:gray", label="measured")
        top.plot(t, y[:, j], "-", lw=1.0, color="tab:blue", label="model")
        top.set_ylabel(f"{name} ({UNITS[name]})")
        top.tick_params(labelbottom=False)
        if j == 0:
            top.legend(loc="best", fontsize="small")
        bottom = fig.add_subplot(grid[row + 1, col], sharex=top)
        bottom.plot(t, v[:, j], ".", ms=2.5, color="tab:red")
        bottom.axhline(0.0, color="black", lw=0.6)
        bottom.set_ylabel(f"{residuals.rstrip('s')} ({UNITS[name]})")
        bottom.set_xlabel("t since first sample (s)")
        bottom.set_title(f"RMS {rms[j]:.3g} {UNITS[name]}", fontsize="small", loc="right")
    state = "converged" if fit.converged else f"NOT converged: {fit.reason}"
    fig.suptitle(f"{title}: {method}, {fit.iterations} iterations, {state}", fontsize="medium")
    fig.savefig(path, dpi=80, format="png")
