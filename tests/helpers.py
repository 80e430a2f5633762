"""Helpers shared by the tests: a task file in the documented form, and central
differences of the mode search's objective in anchored coordinates."""

import numpy as np

GOOD = """
name = "spindle-insertion"
angle_unit = "{unit}"

[noise]
y = 0.00076
z = 0.00076
theta = {theta}
delta = 0.00076

[tolerance]
length = 0.002
angle = {angle}

[constraints]
"h-3"  = {{ model = "body_vertex_edge", vertex = "h", edge = "3" }}
"b-10" = {{ model = "body_vertex_edge", vertex = "b", edge = "10" }}
"d-16" = {{ model = "head_vertex_edge", vertex = "d", edge = "16" }}

[states]
"2"  = []
"27" = ["b-10", "h-3"]
54 = ["b-10", "d-16"]
"""


def write(tmp_path, text, name="task.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def good(unit="rad"):
    if unit == "deg":
        return GOOD.format(unit="deg", theta=0.15, angle=1.0)
    return GOOD.format(unit="rad", theta=0.0026, angle=0.0175)


def anchored_differences(layout, anchors, y, length_scale=1.0, step=1e-6):
    """Central differences, in the anchored coordinates ``y``, of the objective that
    :func:`cspace_bayes.posterior.find_mode` minimises (its gradient) and of the gradient
    that the search uses (its Hessian)."""
    from cspace_bayes.posterior import _anchored_grad_hess, _objective_value, _to_flat

    def value(v):
        return float(_objective_value(_to_flat(layout, anchors, v), layout, length_scale))

    def gradient(v):
        return _anchored_grad_hess(layout, anchors, v, length_scale)[0]

    eye = step * np.eye(len(y))
    numeric_g = np.array([(value(y + e) - value(y - e)) / (2 * step) for e in eye])
    numeric_h = np.array([(gradient(y + e) - gradient(y - e)) / (2 * step) for e in eye])
    return numeric_g, numeric_h
