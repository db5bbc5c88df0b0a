"""Figures and the GIF are written, non-empty and of the right kind."""

import numpy as np
from PIL import Image

import sim


def short_run(steps=30):
    sc = sim.course().replace(steps=steps)
    return sim.simulate(sim.PController(sc), sc, seed=0)


def test_trajectory_and_error_figures_are_written(tmp_path):
    r = short_run()
    fig = sim.plot.plot_trajectory(r)
    fig.savefig(tmp_path / "traj.png")
    sim.plot.plot_errors(r, title="errors").savefig(tmp_path / "err.png")
    for name in ("traj.png", "err.png"):
        img = Image.open(tmp_path / name)
        assert img.size[0] > 200 and img.size[1] > 200
        # not a blank canvas
        assert np.asarray(img.convert("L")).std() > 5


def test_collisions_are_marked():
    sc = sim.Scenario(
        reference=sim.Circle(), obstacles=[[1.0, 0.0, 0.3]], x0=[0.0, 0.0, 0.0], steps=3
    )
    r = sim.simulate(lambda k, x: np.array([1.0, 0.0]), sc, noise=False)
    ax = sim.plot.plot_trajectory(r).axes[0]
    assert "collision" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_gif_has_one_frame_per_stride(tmp_path):
    r = short_run(20)
    path = sim.plot.save_gif(r, tmp_path / "run.gif", stride=4)
    assert path.stat().st_size > 1000
    with Image.open(path) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == len(range(0, 21, 4))
