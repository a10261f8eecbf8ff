"""The paper's reproduction: which runs share one batch."""


def test_the_nominal_start_flies_with_the_alternates_only_when_nothing_but_the_starts_is_disturbed():
    # reproduce rolls the nominal start out in the alternates' batch (one program per controller,
    # not two) when the rollouts see no disturbance; checked by hand: all 172 datasets of
    # paper.h5 bitwise those of the separate runs
    import dataclasses

    from dubins_jax.config import Config, DisturbanceConfig, WindConfig
    from dubins_jax.paper import _starts_only

    d = Config().disturbance
    assert _starts_only(d) and _starts_only(dataclasses.replace(d, kind="uniform", scale=3.0))
    for change in (
        {"control_sigma": 0.1},
        {"drift": (0.1, 0.0)},
        {"actuator_delay": 2},
        {"wind": WindConfig(mean=(0.1, 0.0))},
        {"speed_bias": 0.05},
    ):
        assert not _starts_only(dataclasses.replace(d, **change)), change
    assert isinstance(d, DisturbanceConfig)
