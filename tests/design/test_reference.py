"""The reference profiles: the part by spindle angle against the time profile."""

import numpy as np


def test_the_part_by_angle_is_the_time_profile_under_an_ideal_spindle():
    import dataclasses

    from rtctl.config import default_config
    from rtctl.design.reference import reference_at_angle_m, reference_m

    for rpm, lobes, harmonics in ((3000.0, 2, []), (1234.5, 3, [[2, 0.1, 0.4], [3, -0.05, 1.0]])):
        ref = dataclasses.replace(default_config().reference, rpm=rpm, lobes=lobes,
                                  harmonics=harmonics)
        t = np.linspace(0.0, ref.duration_s, 4001)
        theta = 2 * np.pi * rpm / 60.0 * t
        np.testing.assert_allclose(reference_at_angle_m(ref, theta, t), reference_m(ref, t),
                                   rtol=0, atol=1e-12 * ref.stroke_m + 1e-18)
        # a whole revolution later the part is the same, whatever the time
        mid = np.full_like(t, 0.5 * ref.duration_s)
        np.testing.assert_allclose(reference_at_angle_m(ref, theta + 2 * np.pi, mid),
                                   reference_at_angle_m(ref, theta, mid), atol=1e-15)
