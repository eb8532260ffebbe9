"""Plots and the paper comparison: the figures hold what they claim (panels, shared colour
scale, SP, stability boundary, red/blue/black lines), selections fail clearly, and the README's
comparison block is what the shipped sweeps give now."""

from pathlib import Path

import numpy as np
import pytest

from jaxcable import maps as sw
from jaxcable.cli import main
from jaxcable.errors import PlotError
from jaxcable.io import load_sweep
from jaxcable.report import comparison
from jaxcable.report.figures import MAP_BLOCK, replace_block
from jaxcable.report.plots import line_envelope, plot_dataset, plot_lines, plot_maps, select

_BEGIN, _END = MAP_BLOCK
ROOT = Path(__file__).resolve().parent.parent
SWEEPS = ROOT / "sweeps"


@pytest.fixture(scope="module")
def maps():
    spec = load_sweep(SWEEPS / "fig5_fig6.toml", ["grid.x.num=49", "grid.y.num=33"]).spec
    return sw.compute(spec)


@pytest.fixture(scope="module")
def lines():
    spec = load_sweep(SWEEPS / "fig7.toml", ["lines.distance.step=0.1"]).spec
    return sw.compute(spec)


def test_maps_share_a_colour_scale_and_mark_sp_and_boundary(maps):
    fig = plot_maps(maps, "both")
    axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    assert len(axes) == 4
    for row, name in enumerate(("a_max", "a_min")):
        limits = {ax.collections[0].norm.vmin for ax in axes[2 * row : 2 * row + 2]}
        assert len(limits) == 1  # one colour scale per variable, across the variants
        assert np.isclose(limits.pop(), float(maps[name].min()))
    for ax in axes:
        labels = [c.get_label() for c in ax.collections]
        assert "SP" in labels
        # The a_min = 0 contour: a ContourSet among the artists (the zone exists on this plane).
        assert any(type(c).__name__ == "QuadContourSet" for c in ax.collections), labels


def test_lines_are_red_blue_and_black(lines):
    fig = plot_lines(lines)
    ax = fig.axes[0]
    colours = [ln.get_color() for ln in ax.get_lines()]
    assert colours.count("tab:red") == 9 and colours.count("tab:blue") == 9
    assert colours.count("k") == 2
    env_max, env_min = line_envelope(lines)
    hi = lines.a_max.sel(actuator=True)
    np.testing.assert_allclose(env_max.sel(actuator=True), hi.min("direction"), equal_nan=True)
    np.testing.assert_allclose(
        env_min.sel(actuator=True), lines.a_min.sel(actuator=True).max("direction"), equal_nan=True
    )
    # Where the envelope crosses (max of minima above min of maxima) no acceleration is
    # admissible on every line; the summary reports those distances.
    summary = comparison.lines_summary(lines)
    crossed = (env_min > env_max).sel(actuator=True)
    np.testing.assert_allclose(
        summary[True]["envelope_empty_m"], lines.distance.values[crossed.values], atol=1e-9
    )


def test_selection_errors_name_the_dimension():
    spec = load_sweep(SWEEPS / "rho_sweep.toml", ["grid.x.num=9", "grid.y.num=7"]).spec
    ds = sw.compute(spec)
    with pytest.raises(PlotError, match=r"one value of \['rho'\].*sel=\{'rho': 0.02\}") as info:
        plot_dataset(ds)
    # Library terms in the message, the command line's in cli_message().
    assert "--sel" not in str(info.value) and "--sel rho=0.02" in info.value.cli_message()
    assert plot_dataset(ds, sel={"rho": 0.031}).axes  # nearest value 0.03
    assert float(select(ds, {"rho": 0.031}, keep=("actuator", "x", "y")).rho) == 0.03
    with pytest.raises(PlotError, match="'height' is no dimension"):
        select(ds, {"height": 1.0})
    with pytest.raises(PlotError, match="var: expected a_max, a_min or both"):
        plot_maps(ds, "a_mid", sel={"rho": 0.03})


def test_plot_cli_errors(tmp_path, capsys):
    spec = load_sweep(SWEEPS / "rho_sweep.toml", ["grid.x.num=9", "grid.y.num=7"]).spec
    from jaxcable.runs import run_sweep

    run_sweep(spec, tmp_path / "r.zarr", progress=False)
    assert main(["plot", str(tmp_path / "r.zarr"), "--out", str(tmp_path / "a.png")]) == 2
    assert "--sel rho=" in capsys.readouterr().err
    out = tmp_path / "b.png"
    assert main(["plot", str(tmp_path / "r.zarr"), "--sel", "rho=0.04", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert main(["plot", str(tmp_path / "none.zarr"), "--out", str(out)]) == 2
    assert "not a jaxcable store" in capsys.readouterr().err


def test_readme_comparison_matches_the_shipped_sweeps():
    data = {}
    for name in ("fig5_fig6", "fig7", "fig5_margin"):
        sf = load_sweep(SWEEPS / f"{name}.toml")
        spec, chunk = sf.spec, sf.chunk_items
        data[name] = sw.compute(spec, chunk)
    block = comparison.comparison_markdown(
        comparison.map_summary(data["fig5_fig6"]),
        comparison.margin_summary(data["fig5_margin"]),
        comparison.lines_summary(data["fig7"]),
    )
    readme = (ROOT / "README.md").read_text()
    assert replace_block(readme, block) == readme, "run `jaxcable figures` and commit README.md"
    for name in ("fig5_max_accel.png", "fig6_min_accel.png", "fig7_lines.png"):
        assert (ROOT / "figures" / name).stat().st_size > 20_000
        assert f"figures/{name}" in readme
    # The claims the README makes, checked on the numbers themselves.
    summary = comparison.map_summary(data["fig5_fig6"])
    assert abs(summary[True]["max_a_max"] - 28.0) < 0.5  # the paper's 28 (notes: about 28)
    assert 29.0 < summary[False]["max_a_max"] < 30.0  # notes: 29.4-29.6 inside the frame
    assert summary[True]["max_a_max"] < summary[False]["max_a_max"]
    assert summary[False]["argmax_to_broken_anchor_m"] < 0.2  # near cable 3's anchor
    assert summary[True]["stable_share"] > 0.2


def test_replace_block_needs_markers():
    text = f"a\n{_BEGIN}\nold\n{_END}\nb"
    assert replace_block(text, "new\n") == f"a\n{_BEGIN}\nnew\n{_END}\nb"
    with pytest.raises(ValueError, match="markers"):
        replace_block("no markers", "x")
