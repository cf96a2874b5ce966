"""Plots name the model (not its class), give the stimulus with its unit (T in K), show Fig. S2's
373 K line in the legend, and keep Fig. 7's inset label inside the figure; the convergence
plot's title describes the geometry by its parameters. (The convergence plot's dropped panel
for a quantity exact on every mesh is tested in tests/studies/test_studies.py.)"""

import matplotlib

matplotlib.use("Agg")


from gelkit_builtins.labels import model_label, stimulus_label, stimulus_value  # noqa: E402
from gelkit_builtins.models.constant_chi import ConstantChi  # noqa: E402
from gelkit_builtins.models.peo import PEODormidontova  # noqa: E402
from gelkit_builtins.scenes.amax_map import AmaxMap  # noqa: E402
from gelkit_builtins.scenes.peo_scenes import ChiCurves, TPhiCurves  # noqa: E402


class _Run:
    """Collects what a scene writes."""

    def __init__(self):
        self.figures = {}

    def write_csv(self, *a, **k):
        pass

    def log(self, *a, **k):
        pass

    def save_figure(self, fig, name):
        self.figures[name] = fig


def _texts(fig):
    out = [t.get_text() for t in fig.texts]
    for ax in fig.axes:
        out += [ax.get_title(), ax.get_xlabel(), ax.get_ylabel()]
        leg = ax.get_legend()
        if leg is not None:
            out += [t.get_text() for t in leg.get_texts()]
    return out


def test_labels_of_the_built_in_models():
    assert model_label(PEODormidontova()) == "PEO (Dormidontova)"
    assert model_label(ConstantChi()) == "constant chi"
    assert stimulus_label(PEODormidontova()) == "T (K)" and stimulus_value(PEODormidontova(), 300) == "T = 300 K"
    assert stimulus_label(ConstantChi()) == r"$\chi$"


def test_amax_map_title_names_the_model():
    scene = AmaxMap(AmaxMap.Params(nv_vm=[1e-3], alpha0=0.8, phi_i={"start": 0.05, "stop": 0.2, "num": 3},
                                   eps_par={"start": 0.0, "stop": 0.5, "num": 3}), model=ConstantChi())
    run = _Run()
    scene.run(run)
    (fig,) = run.figures.values()
    assert any(t.startswith("constant chi: Nv/V$_m$ = 0.001") for t in _texts(fig)), _texts(fig)
    assert not any("ConstantChi" in t for t in _texts(fig))


def test_fig_s2_has_t_in_kelvin_and_the_373_k_line_in_its_legend():
    scene = TPhiCurves(TPhiCurves.Params(phi={"start": 0.05, "stop": 0.5, "num": 12}, phi_c=[0.1]),
                       model=PEODormidontova())
    run = _Run()
    summary = scene.run(run)
    assert summary["headline"]["free T at phi=0.05 .. 0.5"].endswith(" K")  # the summary too
    texts = _texts(run.figures["t_phi.png"])
    assert "T (K)" in texts
    assert "373.15 K: water boils (1 atm)" in texts
    assert any(t.startswith("PEO (Dormidontova): ") for t in texts)


def test_chi_curves_legend_gives_t_in_kelvin():
    scene = ChiCurves(ChiCurves.Params(stimulus=[300.0, 350.0], phi={"start": 0.05, "stop": 0.5, "num": 10}),
                      model=PEODormidontova())
    fig = scene.plot(scene.compute())
    texts = _texts(fig)
    assert "T = 300 K" in texts and "T = 350 K" in texts
    assert any("PEO (Dormidontova)" in t for t in texts)


def test_fig7_inset_label_is_not_clipped():
    from gelkit_builtins.scenes.cell_plots import _fig7

    rows = [{"geometry.l_over_d": x, "A": 1.0 + 0.006 * x, "alpha_perp": 0.8 - 0.001 * x,
             "alpha_par": 0.84 + 0.002 * x} for x in (5, 10, 20, 50)]
    fig = _fig7(rows, ["geometry.l_over_d"])
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    main, inset = fig.axes[0], fig.axes[0].child_axes[0]
    label = inset.xaxis.label.get_window_extent(r)
    ticks = [t.get_window_extent(r) for t in main.xaxis.get_ticklabels() if t.get_text()]
    assert label.y0 > main.get_window_extent(r).y0              # above the main axis line
    assert all(label.y0 > t.y1 for t in ticks)                  # clear of the main tick labels
    assert inset.get_ylabel() == r"$\alpha$"


CLASS_NAMES = ("PEODormidontova", "ConstantChi", "PackedCell", "FiberCell")


def test_fig3_names_both_models_and_no_class():
    scene = AmaxMap(AmaxMap.Params(nv_vm=[0.002], alpha0=0.8, compare_constant_chi=True,
                                   phi_i={"start": 0.05, "stop": 0.2, "num": 3},
                                   eps_par={"start": 0.0, "stop": 0.5, "num": 3}), model=PEODormidontova())
    run = _Run()
    scene.run(run)
    (fig,) = run.figures.values()
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert [t.split(":")[0] for t in titles] == ["PEO (Dormidontova)", "constant chi"], titles
    assert not any(c in t for t in _texts(fig) for c in CLASS_NAMES)


def test_convergence_title_describes_a_geometry_without_fiber_cell_lengths():
    """The convergence plot's title gives the cell's lengths; a geometry without them (packed
    cells) is described by its own parameters, never by its class name."""
    from types import SimpleNamespace

    from gelkit_builtins.geometry.fiber_cell import FiberCell, Params as FiberParams
    from gelkit_builtins.geometry.packing import PackedCell, Params as PackedParams
    from gelkit_builtins.scenes.convergence import Convergence

    def title(geometry):
        return Convergence._title(SimpleNamespace(geometry=geometry))

    fiber = title(FiberCell(FiberParams(d=10.0, l=30.0, L=30.0, D_over_d=3.0)))
    assert fiber == "d = 10 nm, l = 30 nm, D = 30 nm, L = 30 nm"
    packed = title(PackedCell(PackedParams(packing="square", fiber_fraction=0.3)))
    assert packed.startswith("packing = square, d = 10") and "fiber_fraction = 0.3" in packed
    assert not any(c in packed for c in CLASS_NAMES)


def test_fig7_png_keeps_the_inset_label_inside_the_saved_image(tmp_path):
    """Rendered as the run saves it (bbox_inches="tight"): the inset's l/d label lies inside the
    image and inside the main axes."""
    from gelkit_builtins.scenes.cell_plots import _fig7

    rows = [{"geometry.l_over_d": x, "A": 1.0 + 0.25 * (1 - 2.0 ** (-x / 10)), "alpha_perp": 0.8 - 0.001 * x,
             "alpha_par": 0.84 + 0.002 * x} for x in (5, 10, 20, 50)]
    fig = _fig7(rows, ["geometry.l_over_d"])
    fig.savefig(tmp_path / "fig7.png", dpi=100, bbox_inches="tight")
    r = fig.canvas.get_renderer()
    main, inset = fig.axes[0], fig.axes[0].child_axes[0]
    label, box = inset.xaxis.label.get_window_extent(r), main.get_window_extent(r)
    assert inset.get_xlabel() == "l/d"
    assert box.x0 < label.x0 < label.x1 < box.x1 and box.y0 < label.y0 < label.y1 < box.y1
    assert (tmp_path / "fig7.png").stat().st_size > 5_000
