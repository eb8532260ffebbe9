"""Robot layouts shared by the tests (6- and 8-cable robots beside the paper's)."""

import numpy as np

import jaxcable as jc


def hexagon_robot(**kw):
    """A 6-cable suspended robot: anchors on a hexagon of radius 1.5 m at 2 m height."""
    ang = np.arange(6) * np.pi / 3
    anchors = np.stack([1.5 * np.cos(ang), 1.5 * np.sin(ang), np.full(6, 2.0)], axis=1)
    return jc.paper_robot(anchors=anchors, **kw)


def cube_robot(**kw):
    """An 8-cable fully constrained robot: anchors at the corners of a 2 m cube."""
    corners = np.array([[x, y, z] for z in (0.0, 2.0) for y in (0.0, 2.0) for x in (0.0, 2.0)])
    defaults = dict(tau_max=80.0)
    defaults.update(kw)
    return jc.paper_robot(anchors=corners, **defaults)


def random_robot(make, rng):
    """A robot of layout ``make`` with seeded random mass, tension bounds and motors."""
    m = make().n_cables
    return make(
        mass=rng.uniform(1.0, 5.0),
        tau_min=rng.uniform(0.0, 10.0),
        tau_max=rng.uniform(30.0, 80.0),
        rho=rng.uniform(0.02, 0.05, size=m),
        jm=rng.uniform(1e-4, 1e-3, size=m),
        b=rng.uniform(0.0, 5e-3),
        c_min=rng.uniform(-3.0, -1.0, size=m),
        c_max=rng.uniform(1.0, 3.0),
    )


# Boxes from which random positions are drawn per layout (a margin outside the frame so that
# infeasible poses occur).
LAYOUT_BOXES = {
    "paper": ([-0.3, -0.3, -0.6], [2.7, 1.9, 0.95]),
    "hex6": ([-1.8, -1.8, -0.5], [1.8, 1.8, 1.9]),
    "cube8": ([-0.2, -0.2, -0.2], [2.2, 2.2, 2.2]),
}
