"""Figures a reader understands (umpjax/reporting/charts.py, gifs.py, training_curves.py):
the paper's labels and one colour per policy in every legend, log-scale collision axes,
titled training curves without constant panels, and a GIF with a legend that stays cheap
for large teams."""

import json
import os

import numpy as np
import pytest
from PIL import Image

import umpjax.learning  # noqa: F401  (registers the stages: the paper's labels of gnn_<stage>)
from umpjax.policies import policy_names
from umpjax.reporting import charts, figures as figures_module, gifs, paper, training_curves
from umpjax.reporting.grid import Grid, row_key
from umpjax.sim.world import WorldParams
from umpjax.storage import pretrained


def _legend(fig):
    (ax,) = [a for a in fig.axes if a.get_legend()]
    return {t.get_text(): h.get_color() for t, h in zip(ax.get_legend().texts, ax.get_lines())}


def _curve(value):
    mean = np.full(11, value)
    return mean, 0 * mean, np.stack([mean, mean])


def test_legends_use_the_papers_labels_and_one_colour_per_policy(tmp_path, monkeypatch):
    figures = []
    monkeypatch.setattr(charts, "save_figure", lambda fig, path, dpi=120: figures.append(fig))
    charts.plot_coverage({"gnn_apg": _curve(0.7), "hop1": _curve(0.6)}, 0.1, "c.png")
    charts.plot_coverage({"lsap": _curve(0.8), "gnn_apg": _curve(0.7)}, 0.1, "c2.png")
    first, second = (_legend(fig) for fig in figures)
    assert list(first) == ["GNN (APG)", "1-Hop"] and list(second) == ["LSAP", "GNN (APG)"]
    assert first["GNN (APG)"] == second["GNN (APG)"] == charts.policy_color("gnn_apg")
    assert len({charts.policy_color(n) for n in ("lsap", "capt", "hop0", "hop1", "gnn_il")}) == 5
    assert charts.policy_label("hop2") == "hop2" and charts.policy_label("gnn") == "GNN"


def _row(delay, coverage, collisions):
    return {
        "comm_interval": delay,
        "discounted_coverage": coverage,
        "discounted_coverage_std": 0.02,
        "collisions": collisions,
        "collisions_std": 0.1 * collisions,
    }


def test_collisions_that_span_decades_are_on_a_log_axis(monkeypatch):
    figures = []
    monkeypatch.setattr(charts, "save_figure", lambda fig, path, dpi=120: figures.append(fig))
    wide = {"gnn_apg": [_row(0, 0.71, 0.56), _row(1, 0.70, 33.4)], "hop0": [_row(0, 0.58, 1e4)]}
    narrow = {"gnn_apg": [_row(0, 0.71, 200.0), _row(1, 0.70, 330.0)]}
    charts.plot_delay(wide, "d.png")
    charts.plot_delay(narrow, "d2.png")
    assert [fig.axes[1].get_yscale() for fig in figures] == ["symlog", "linear"]
    assert [t.get_text() for t in figures[0].axes[0].get_legend().texts] == ["GNN (APG)", "0-Hop"]


def test_training_curves_have_a_title_and_no_constant_panel(tmp_path):
    os.makedirs(tmp_path / "logs")
    (tmp_path / "config.json").write_text(
        json.dumps({"world": {"n_agents": 50, "density": 1.0}, "apg": {"n_agents": 0}})
    )
    (tmp_path / "logs" / "apg.csv").write_text(
        "epoch,collisions,coverage,skipped\n"
        + "".join(f"{e},{1000 / (e + 1) ** 3},{e / 20},0.0\n" for e in range(20))
    )
    fig = training_curves.training_curves_figure(str(tmp_path / "logs" / "apg.csv"))
    assert fig._suptitle.get_text() == "GNN (APG) training, N = 50, ρ = 1"
    shown = [ax.get_title() for ax in fig.axes if ax.get_visible()]
    # the paper's names with their units, not the log's column names
    assert shown == [
        training_curves.CURVE_TITLES["collisions"],
        training_curves.CURVE_TITLES["coverage"],
    ]
    assert shown[0] == "collisions per simulation (pair-steps < 2R)"
    assert fig.axes[0].get_yscale() == "symlog"
    assert any(
        "windows skipped (non-finite gradients) = 0 throughout" in t.get_text() for t in fig.texts
    )
    shipped = os.path.join(pretrained.path("cpu"), "logs", "il.csv")
    assert training_curves.training_title(shipped) == "GNN (IL) training, N = 50, ρ = 1"


def test_td3s_return_shares_the_panel_of_the_q_it_checks():
    epochs = np.arange(1.0, 6.0)
    fig = training_curves.training_curves_figure(
        {"epoch": epochs, "start_q": 2 * epochs, "start_return": 60 + epochs}, title="t"
    )
    (panel,) = [ax for ax in fig.axes if ax.get_visible()]
    assert panel.get_title() == training_curves.CURVE_TITLES["start_q"]
    np.testing.assert_array_equal(panel.lines[-1].get_ydata(), 60 + epochs)
    assert panel.get_legend().texts[-1].get_text() == "Monte-Carlo return"


def test_the_papers_numbers_are_on_the_figures_where_it_has_them(tmp_path, monkeypatch):
    """Fig. 3's legend, Fig. 6's (N = 100, ρ = 1) cell and the delay plot's Δ = 0 point
    show Table I's number of each policy the paper has (a row's `paper_*` fields), labelled
    as the paper's; GNN (APG), not the paper's method, and the other cells show none."""
    figures = []
    monkeypatch.setattr(charts, "save_figure", lambda fig, path, dpi=120: figures.append(fig))
    grid = Grid(("lsap", "gnn_td3", "gnn_apg"), (50, 100), (1.0, 2.0), comm_intervals=(0.0, 0.5))
    rows, curves = [], {}
    for name, n, d, _, delay in ((p, *cell) for p in grid.policies for cell in grid.cells):
        world = WorldParams(n_agents=n, density=d, comm_interval=delay)
        rows.append(
            {
                "policy": name,
                "n_agents": n,
                "density": d,
                "scenario": "uniform",
                "comm_interval": delay,
                "num_sims": 2,
                "discounted_coverage": 0.5,
                "discounted_coverage_std": 0.01,
                "collisions": 3.0,
                "collisions_std": 0.1,
                **paper.paper_values(policy_names.paper_label(name), world),
            }
        )
        curves[row_key(rows[-1])] = _curve(0.5)
    figures_module.write_figures(rows, curves, grid, 0.1, str(tmp_path))
    coverage, heatmap, delay = (figures[0], figures[3], figures[4])  # then Figs. 4, 5

    assert list(_legend(coverage)) == [
        "LSAP: 0.500 (paper 0.84)",
        "GNN (TD3): 0.500 (paper 0.76)",
        "GNN (APG): 0.500",
    ]
    panels = {ax.get_title(): [t.get_text() for t in ax.texts] for ax in heatmap.axes[:3]}
    assert panels == {
        "LSAP": ["0.50", "0.50\npaper 0.84", "0.50", "0.50"],  # rows ρ, columns N
        "GNN (TD3)": ["0.50", "0.50\npaper 0.76", "0.50", "0.50"],
        "GNN (APG)": ["0.50"] * 4,
    }
    coverage_legend, collisions_legend = (
        [t.get_text() for t in ax.get_legend().texts] for ax in delay.axes
    )
    assert set(coverage_legend) == {
        "LSAP",
        "LSAP, paper (Table I): 0.84",
        "GNN (TD3)",
        "GNN (TD3), paper (Table I): 0.76",
        "GNN (APG)",
    }
    assert collisions_legend == [
        "LSAP, paper (Table I): 4.10",
        "GNN (TD3), paper (Table I): 0.02",
    ]


@pytest.mark.parametrize("radius,same", [(0.1, True), (0.3, False), (2.0, True)])
def test_the_gifs_neighbour_test_is_all_pairs(radius, same):
    rng = np.random.default_rng(1)
    a, b = rng.uniform(-1, 6, (300, 2)), rng.uniform(0, 5, (300, 2))
    a = b if same else a
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    if same:
        np.fill_diagonal(d, np.inf)
    np.testing.assert_array_equal(gifs._within(a, b, radius, same), d.min(axis=1) < radius)


def test_a_large_teams_gif_has_fewer_frames_no_edges_and_says_so(tmp_path, monkeypatch):
    monkeypatch.setattr(gifs, "EDGES_MAX_N", 50)
    monkeypatch.setattr(gifs, "MAX_ROBOT_FRAMES", 1000)
    rng = np.random.default_rng(0)
    texts = []
    original = gifs._gif_legend

    def legend(fig, edges, radius, coverage_radius):
        original(fig, edges, radius, coverage_radius)
        texts.append((fig, edges))

    monkeypatch.setattr(gifs, "_gif_legend", legend)
    positions = rng.uniform(0, 10, (201, 100, 2))
    path = gifs.animate_rollout(
        positions, positions[0], 0.05, 0.2, 10.0, 3, str(tmp_path / "r.gif")
    )
    with Image.open(path) as gif:
        assert gif.n_frames == 11  # every 21st of 201 states, and the last
    ((fig, edges),) = texts
    assert not edges
    notes = " ".join(t.get_text() for t in fig.texts)
    assert "one frame every 21 steps (N = 100)" in notes and "edges not drawn above N = 50" in notes
    labels = [t.get_text() for t in fig.legends[0].texts]
    assert labels == [
        "robot (R = 0.05 m)",
        "colliding (< 2R)",
        "goal",
        "covered goal (a robot within 0.2 m)",
    ]
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x (m)", "y (m)")
    assert any(t.get_text() == "1 m" for t in ax.texts)  # the scale bar
