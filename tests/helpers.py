"""Helpers shared by the tests: a task file in the documented form."""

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
