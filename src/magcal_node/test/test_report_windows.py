"""The report of a calibration over time: the parameters per window with error bars."""

from __future__ import annotations

from magcal_node.report.windows import figure_windows, write_windows_report


def result_of_three_windows() -> dict:
    """Return an orbit result of three windows, a drift of b0_1 flagged in the last."""
    names, units = ['b0_1', 'S0_1', 'rx'], ['T', '1', 'rad']
    windows = []
    for i, (b0, s0, rx) in enumerate([(350e-9, 1.0012, 5e-4), (350.1e-9, 1.0012, 5e-4),
                                      (352e-9, 1.00121, 5.01e-4)]):
        windows.append({'start_s': i * 86400.0, 'stop_s': (i + 1) * 86400.0 - 1.0,
                        'readings': 86400, 'parameters': dict(zip(names, (b0, s0, rx))),
                        'std': dict(zip(names, (0.05e-9, 5e-7, 3e-6))),
                        'scalar_residual_rms_T': 0.141e-9,
                        'vector_residual_rms_T': [3.3e-9, 3.2e-9, 3.3e-9]})
    trends = [{'name': n, 'slope_per_s': 1e-14 if n == 'b0_1' else 0.0, 'slope_std': 1e-16,
               'intercept': windows[0]['parameters'][n], 'intercept_std': 1e-12}
              for n in names]
    return {'names': names, 'units': units, 'windows': windows, 'trends': trends,
            'drifts': [{'name': 'b0_1', 'window': 2, 'difference': 1.9e-9, 'sigmas': 27.0}],
            'warnings': ['parameter_drift: b0_1 changed by 1.9e-09 T from window 1 to '
                         'window 2 (27.0 combined sigma)']}


def test_every_parameter_has_a_panel_with_an_error_bar_per_window():
    figure = figure_windows(result_of_three_windows())
    axes = figure.get_axes()
    assert len(axes) == 3
    # one error-bar container per panel, three windows each
    for ax in axes:
        (bars,) = ax.containers
        assert len(bars.lines[0].get_xdata()) == 3
    assert 'b0_1 [nT]' in axes[0].get_title()
    # the flagged window is marked on b0_1 only
    assert any(line.get_marker() == 'x' for line in axes[0].get_lines())
    assert not any(line.get_marker() == 'x' for line in axes[1].get_lines())


def test_the_report_folder_holds_the_figure_and_a_page_with_the_warning(tmp_path):
    paths = write_windows_report(result_of_three_windows(), tmp_path / 'report')
    assert [p.name for p in paths] == ['parameters_over_time.png', 'index.html']
    assert paths[0].read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    page = paths[1].read_text()
    assert 'parameters_over_time.png' in page and 'parameter_drift: b0_1' in page
