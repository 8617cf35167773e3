"""The estimators' schedule (estimation/estimators.py): its checks and the views the score reads.
The estimators themselves run in the module, multi-start and refinement tests
(tests/lightning_modules, tests/estimation)."""

import pytest
import torch

from estimation.estimators import Schedule
from estimation.loop import Views


@pytest.mark.parametrize(("iterations", "views_every"), [(0, 2), (3, 0)])
def test_a_schedule_needs_an_iteration_and_a_view_interval(iterations, views_every):
    with pytest.raises(ValueError, match="iterations and views_every must be at least 1"):
        Schedule(iterations, views_every)


def test_the_last_iteration_uses_one_view_more_every_views_every_iterations():
    valid = torch.tensor([[True, True, True, True], [True, True, False, False]])
    views = Views(
        torch.zeros(2, 4, 2, 2),
        torch.zeros(2, 4, 2, 2, dtype=torch.bool),
        torch.eye(3).expand(2, 4, 3, 3),
        torch.eye(4).expand(2, 4, 4, 4),
        valid,
    )
    # iterations 0..4 with a view every 2: the last (4) uses views 0, 1, 2 where they are valid
    assert Schedule(5, 2).last_views(views).tolist() == [
        [True, True, True, False],
        [True, True, False, False],
    ]
    assert Schedule(1, 2).last_views(views).tolist() == [[True, False, False, False]] * 2
