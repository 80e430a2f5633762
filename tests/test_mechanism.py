"""Whether motion within a state can determine a constraint held there: checked at random
geometry, so that a mechanism is found whatever a fit's estimates are."""

import numpy as np
import pytest

from cspace_bayes.mechanism import motion_determines
from cspace_bayes.task import load_task
from tests.test_advice import TRAMMEL_TASK

#: The trammel with its front corner f on the head, whose δ moves: a spare degree of
#: freedom, so a rich motion of state wall determines f-wall.
ON_THE_HEAD = TRAMMEL_TASK.replace(
    '"f-wall" = { model = "body_vertex_edge"', '"f-wall" = { model = "head_vertex_edge"'
).replace("[tolerance]", "delta = 0.00076\n\n[tolerance]")


@pytest.mark.slow
def test_a_trammel_is_a_mechanism_and_a_spare_degree_of_freedom_is_not(tmp_path):
    (tmp_path / "trammel.toml").write_text(TRAMMEL_TASK, encoding="utf-8")
    (tmp_path / "head.toml").write_text(ON_THE_HEAD, encoding="utf-8")
    trammel, head = load_task(tmp_path / "trammel.toml"), load_task(tmp_path / "head.toml")
    assert head.constraints["f-wall"].model.uses_head
    q0 = np.array([0.3, 0.0, 0.3, 0.005])
    # r and the floor are fixed by state floor; f and the wall move along one curve.
    assert not motion_determines(trammel, "f-wall", "wall", q0)
    assert not motion_determines(trammel, "f-wall", "wall", q0, seed=7)  # any geometry
    assert motion_determines(head, "f-wall", "wall", q0)
