"""Figures and the markdown report of a comparison (the paper's Figs. 5-16, side by side).

matplotlib is used with its non-interactive Agg back end; nothing here opens a window.
"""

from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np


def pyplot():
    """Give matplotlib.pyplot on the Agg back end, imported on first use.

    Most processes that import this module never draw (a tracker run without ``plot``):
    matplotlib would add 0.6 s to each one's start.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot
    return matplotlib.pyplot


CONFIG_TITLES = {
    'a': '(a) kinematic, ideal velocity plant',
    'b': '(b) kinematic only, dynamic robot',
    'c': '(c) kinematic + computed torque',
    'd': '(d) kinematic + adaptive computed torque',
}

TRUE_METRIC_LABELS = (
    ('true_rms_position_error_m', 'RMS position error, steady, true pose [m]', '{:.3g}'),
    ('true_max_position_error_m', 'max position error, steady, true pose [m]', '{:.3g}'),
    ('true_rms_heading_error_rad', 'RMS heading error, steady, true pose [rad]', '{:.3g}'),
)
METRIC_LABELS = (
    ('settle_time_s', 'settle time [s]', '{:.2f}'),
    ('rms_position_error_m', 'RMS position error, steady [m]', '{:.3g}'),
    ('max_position_error_m', 'max position error, steady [m]', '{:.3g}'),
    ('rms_heading_error_rad', 'RMS heading error, steady [rad]', '{:.3g}'),
    ('transient_rms_position_error_m', 'RMS position error, transient [m]', '{:.3g}'),
    ('whole_rms_position_error_m', 'RMS position error, whole run [m]', '{:.3g}'),
    ('convergence_time_s', 'convergence time (0.1 m) [s]', '{:.2f}'),
    ('iae_position_m_s', 'IAE position [m s]', '{:.3f}'),
    ('control_effort_N2m2s', 'control effort, delivered [N^2 m^2 s]', '{:.3f}'),
    ('commanded_control_effort_N2m2s', 'control effort, commanded [N^2 m^2 s]', '{:.3f}'),
    ('peak_torque_Nm', 'peak wheel torque, delivered [N m]', '{:.3f}'),
    ('commanded_peak_torque_Nm', 'peak wheel torque, commanded [N m]', '{:.3f}'),
    ('saturation_fraction', 'saturated steps [fraction]', '{:.4f}'),
)


def _below_resolution(metrics: Mapping) -> str:
    return ' (below one encoder count)' if metrics.get('steady_below_resolution') else ''


class Signals:
    """What a figure needs of one run: named columns of equal length (numpy arrays)."""

    def __init__(self, columns: Mapping[str, np.ndarray]):
        self.columns = dict(columns)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]


def _format(value: Optional[float], pattern: str) -> str:
    return 'n/a' if value is None else pattern.format(value)


def metrics_table(metrics_by_run: Mapping[str, Mapping[str, Optional[float]]]) -> str:
    """Format the metrics as a markdown table, one column per run."""
    names = list(metrics_by_run)
    lines = ['| metric | ' + ' | '.join(names) + ' |',
             '|---|' + '---|' * len(names)]
    for key, label, pattern in METRIC_LABELS:
        cells = [_format(metrics_by_run[name].get(key), pattern)
                 + (_below_resolution(metrics_by_run[name]) if key == 'rms_position_error_m'
                    else '') for name in names]
        lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    # Runs on encoder odometry: the figures above are what the controller saw; the true
    # pose's follow, named so.
    for key, label, pattern in TRUE_METRIC_LABELS:
        if any(key in metrics_by_run[name] for name in names):
            cells = [_format(metrics_by_run[name].get(key), pattern) for name in names]
            lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def _columns(runs: Mapping[str, Signals], rows: int, title: str):
    # One y-scale per row across the configurations, so that they compare at a glance.
    figure, axes = pyplot().subplots(rows, len(runs),
                                     figsize=(4.6 * len(runs), 2.6 * rows + 0.6),
                                     squeeze=False, sharex='row', sharey='row')
    figure.suptitle(title)
    return figure, axes


def plot_paths(runs: Mapping[str, Signals], path: Path, title: str) -> None:
    """x-y path of the tracked point against the reference (Figs. 5, 8, 11, 12)."""
    figure, axes = pyplot().subplots(1, len(runs), figsize=(4.6 * len(runs), 4.8),
                                     squeeze=False)
    figure.suptitle(title)
    for axis, (name, run) in zip(axes[0], runs.items()):
        axis.plot(run['x_ref'], run['y_ref'], 'k--', linewidth=1.0, label='reference')
        axis.plot(run['x'], run['y'], color='tab:blue', linewidth=1.2, label='robot')
        axis.plot(run['x'][:1], run['y'][:1], 'o', color='tab:green', label='robot start')
        axis.plot(run['x_ref'][:1], run['y_ref'][:1], 'o', color='tab:red',
                  label='reference start')
        axis.set_title(CONFIG_TITLES.get(name, name), fontsize=9)
        axis.set_xlabel('x [m]')
        axis.set_ylabel('y [m]')
        axis.set_aspect('equal', adjustable='datalim')
        axis.grid(True, alpha=0.3)
    axes[0][0].legend(fontsize=7, loc='best')
    _save(figure, path)


def plot_errors(runs: Mapping[str, Signals], path: Path, title: str) -> None:
    """e_x, e_y, e_theta against time (Figs. 6, 9, 13, 14), and |e| on a log scale."""
    figure, axes = _columns(runs, 4, title)
    for column, (name, run) in enumerate(runs.items()):
        for row, (key, label) in enumerate((('e_x', 'e_x [m]'), ('e_y', 'e_y [m]'),
                                            ('e_theta', 'e_theta [rad]'))):
            axis = axes[row][column]
            axis.plot(run['t'], run[key], linewidth=1.0)
            axis.set_ylabel(label)
            axis.grid(True, alpha=0.3)
        # The steady state is orders of magnitude below the start: only a log scale shows it.
        axis = axes[3][column]
        norm = np.hypot(run['e_x'], run['e_y'])
        axis.semilogy(run['t'], np.maximum(norm, 1e-9), linewidth=1.0)
        axis.axhline(0.1, color='tab:red', linewidth=0.8, linestyle='--', label='0.1 m band')
        axis.set_ylabel('|e| [m]')
        axis.grid(True, which='both', alpha=0.3)
        axes[0][column].set_title(CONFIG_TITLES.get(name, name), fontsize=9)
        axes[-1][column].set_xlabel('t [s]')
    axes[3][0].legend(fontsize=7)
    _save(figure, path)


def plot_velocities(runs: Mapping[str, Signals], path: Path, title: str) -> None:
    """Commanded and actual v and w (Figs. 7, 10, 15, 16)."""
    figure, axes = _columns(runs, 2, title)
    for column, (name, run) in enumerate(runs.items()):
        for row, (commanded, actual, reference, label) in enumerate(
                (('v_cmd', 'v', 'v_ref', 'v [m/s]'), ('w_cmd', 'w', 'w_ref', 'w [rad/s]'))):
            axis = axes[row][column]
            axis.plot(run['t'], run[reference], 'k--', linewidth=0.8, label='reference')
            axis.plot(run['t'], run[commanded], linewidth=1.0, label='commanded')
            axis.plot(run['t'], run[actual], linewidth=1.0, label='actual')
            axis.set_ylabel(label)
            axis.grid(True, alpha=0.3)
        axes[0][column].set_title(CONFIG_TITLES.get(name, name), fontsize=9)
        axes[-1][column].set_xlabel('t [s]')
    axes[0][0].legend(fontsize=7)
    _save(figure, path)


def plot_torques(runs: Mapping[str, Signals], path: Path, title: str) -> None:
    """Wheel torques the motors delivered, solid; the commanded ones, thin and dashed."""
    with_torque = {name: run for name, run in runs.items()
                   if np.isfinite(run['tau_right']).any()}
    if not with_torque:
        return
    figure, axes = _columns(with_torque, 1, title)
    for column, (name, run) in enumerate(with_torque.items()):
        axis = axes[0][column]
        for side, color in (('right', 'tab:blue'), ('left', 'tab:orange')):
            delivered = f'tau_{side}_delivered'
            if delivered in run.columns:
                axis.plot(run['t'], run[f'tau_{side}'], color=color, linewidth=0.6,
                          linestyle='--', label=f'{side}, commanded')
                axis.plot(run['t'], run[delivered], color=color, linewidth=1.0,
                          label=f'{side}, delivered')
            else:
                axis.plot(run['t'], run[f'tau_{side}'], color=color, linewidth=1.0,
                          label=side)
        axis.set_title(CONFIG_TITLES.get(name, name), fontsize=9)
        axis.set_xlabel('t [s]')
        axis.set_ylabel('wheel torque [N m]')
        axis.grid(True, alpha=0.3)
    axes[0][0].legend(fontsize=7)
    _save(figure, path)


def plot_estimates(t_s: np.ndarray, estimates: np.ndarray, names: Sequence[str], path: Path,
                   title: str, needed: Optional[Sequence[float]] = None) -> None:
    """Plot configuration (d)'s estimates over time (shape (N, 5)), and what is needed."""
    figure, axes = pyplot().subplots(len(names), 1, figsize=(7.0, 1.6 * len(names) + 0.8),
                                     sharex=True, squeeze=False)
    figure.suptitle(title)
    for row, name in enumerate(names):
        axis = axes[row][0]
        axis.plot(t_s[:estimates.shape[0]], estimates[:, row], linewidth=1.0, label='estimate')
        if needed is not None:
            axis.axhline(needed[row], color='k', linestyle='--', linewidth=0.8, label='needed')
        axis.set_ylabel(name, fontsize=7)
        axis.grid(True, alpha=0.3)
    axes[-1][0].set_xlabel('t [s]')
    axes[0][0].legend(fontsize=7)
    _save(figure, path)


def plot_summary(path: Path, title: str, t_s: np.ndarray, position_error_m: np.ndarray,
                 robot_xy: np.ndarray, reference_xy: np.ndarray, duty_t_s: np.ndarray,
                 duties: np.ndarray) -> None:
    """Write one run's summary: path against reference, |e| on a log scale, wheel duties.

    Shapes: ``t_s``, ``position_error_m`` (N,); ``robot_xy``, ``reference_xy`` (M, 2) of the
    tracked point; ``duty_t_s`` (K,), ``duties`` (K, 2) left, right (K may be 0).
    """
    figure, axes = pyplot().subplots(1, 3, figsize=(15.0, 4.6))
    figure.suptitle(title)
    path_axis, error_axis, duty_axis = axes
    if len(reference_xy):
        path_axis.plot(reference_xy[:, 0], reference_xy[:, 1], 'k--', linewidth=1.0,
                       label='reference')
    if len(robot_xy):
        path_axis.plot(robot_xy[:, 0], robot_xy[:, 1], color='tab:blue', linewidth=1.2,
                       label='robot')
        path_axis.plot(robot_xy[:1, 0], robot_xy[:1, 1], 'o', color='tab:green',
                       label='robot start')
    path_axis.set_aspect('equal', adjustable='datalim')
    path_axis.set_xlabel('x [m]')
    path_axis.set_ylabel('y [m]')
    path_axis.set_title('path', fontsize=9)
    path_axis.legend(fontsize=7)
    error_axis.semilogy(t_s, np.maximum(position_error_m, 1e-9), linewidth=1.0)
    error_axis.axhline(0.1, color='tab:red', linewidth=0.8, linestyle='--', label='0.1 m band')
    error_axis.set_xlabel('t [s]')
    error_axis.set_ylabel('|e| [m]')
    error_axis.set_title('position error (log scale)', fontsize=9)
    error_axis.legend(fontsize=7)
    if len(duty_t_s):
        duty_axis.plot(duty_t_s, duties[:, 0], linewidth=1.0, label='left')
        duty_axis.plot(duty_t_s, duties[:, 1], linewidth=1.0, label='right')
        duty_axis.legend(fontsize=7)
    duty_axis.set_ylim(-1.05, 1.05)
    duty_axis.set_xlabel('t [s]')
    duty_axis.set_ylabel('PWM duty')
    duty_axis.set_title('wheel duties' if len(duty_t_s) else 'wheel duties (none: config a)',
                        fontsize=9)
    for axis in axes:
        axis.grid(True, which='both', alpha=0.3)
    _save(figure, path)


def _save(figure, path: Path) -> None:
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    pyplot().close(figure)


FIGURES = (('path.png', plot_paths, 'x-y path'),
           ('errors.png', plot_errors, 'tracking errors in the robot frame'),
           ('velocities.png', plot_velocities, 'commanded and actual velocities'),
           ('torques.png', plot_torques, 'wheel torques'))


def write_figures(runs: Mapping[str, Signals], out_dir: Path, label: str) -> List[str]:
    """All the comparison figures into ``out_dir``; returns the file names written."""
    written = []
    for file_name, plot, what in FIGURES:
        plot(runs, out_dir / file_name, f'{label}: {what}')
        if (out_dir / file_name).exists():
            written.append(file_name)
    return written


def write_report(out_dir: Path, heading: str, intro: Sequence[str],
                 metrics_by_run: Mapping[str, Mapping[str, Optional[float]]],
                 figures: Sequence[str], extra_sections: Sequence[str] = ()) -> Path:
    """report.md: what was run, the metrics table, the figures, and any extra sections."""
    lines = [f'# {heading}', '']
    lines.extend(intro)
    lines += ['', '## Metrics', '', metrics_table(metrics_by_run), '']
    for section in extra_sections:
        lines += [section, '']
    lines += ['## Figures', '']
    lines += [f'![{name}]({name})' for name in figures]
    path = out_dir / 'report.md'
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return path


def signals_from_columns(names: Sequence[str], samples: np.ndarray) -> Signals:
    """Signals from a 2-D array whose columns are ``names``."""
    return Signals({name: samples[:, index] for index, name in enumerate(names)})


def condition_table(rows: Sequence[Dict]) -> str:
    """Markdown table of (b) against (c) under several conditions."""
    lines = ['| condition | RMS error (b) [m] | RMS error (c) [m] | max error (b) [m] | '
             'max error (c) [m] | convergence (b) [s] | convergence (c) [s] | '
             'saturated (b) | saturated (c) |',
             '|---|---|---|---|---|---|---|---|---|']
    for row in rows:
        b, c = row['b'], row['c']
        lines.append(
            f"| {row['condition']} | {_format(b['rms_position_error_m'], '{:.3g}')}"
            f'{_below_resolution(b)} | '
            f"{_format(c['rms_position_error_m'], '{:.3g}')}{_below_resolution(c)} | "
            f"{_format(b['max_position_error_m'], '{:.3g}')} | "
            f"{_format(c['max_position_error_m'], '{:.3g}')} | "
            f"{_format(b['convergence_time_s'], '{:.2f}')} | "
            f"{_format(c['convergence_time_s'], '{:.2f}')} | "
            f"{_format(b['saturation_fraction'], '{:.3f}')} | "
            f"{_format(c['saturation_fraction'], '{:.3f}')} |")
    return '\n'.join(lines)
