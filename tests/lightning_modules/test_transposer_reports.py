"""TransPoser's report images, against hand-made inputs."""

import numpy as np

from reports.figures import input_panel


def test_input_panel_colours_surface_maps_and_blanks_unmasked_pixels():
    observed = np.zeros((2, 4, 3, 5))  # 2 views, surface map + mask, 3 × 5 crops
    observed[:, :3] = -0.2
    observed[:, 3, 1, 2] = 1.0  # one masked pixel per view
    predicted, difference = observed.copy(), observed.copy()
    difference[1, :3, 1, 2] = [0.5, -0.5, 0.1]
    panel = input_panel(observed, predicted, difference)
    assert panel.shape == (6, 15, 3)
    np.testing.assert_allclose(panel[1, 2], [0.3, 0.3, 0.3])  # view 0, observed: xyz + 0.5
    np.testing.assert_allclose(panel[3 + 1, 10 + 2], [1.0, 0.0, 0.6])  # view 1, difference, clipped
    assert (panel[0] == 1.0).all() and (
        panel[3 + 2, 5:10] == 1.0
    ).all()  # unmasked pixels are white


def test_input_panel_shows_depth_images_in_grey():
    observed = np.zeros((1, 2, 2, 2))
    observed[0, 0] = [[2.0, 1.0], [0.0, 0.0]]
    observed[0, 1] = [[1.0, 1.0], [0.0, 0.0]]
    panel = input_panel(observed, observed, observed)
    np.testing.assert_allclose(panel[0, 0], [1.0, 1.0, 1.0])  # 2 / 2 + 0.5, clipped
    np.testing.assert_allclose(panel[0, 1], [1.0, 1.0, 1.0])
    observed[0, 0, 0, 1] = -0.5  # a negative difference value
    np.testing.assert_allclose(input_panel(observed, observed, observed)[0, 1], [0.25, 0.25, 0.25])
