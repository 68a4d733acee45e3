import pytest

from dagger_lightning.dagger.schedules import BetaSchedule


def test_schedules():
    assert [BetaSchedule("first-round-only", 3)(i) for i in range(3)] == [1.0, 0.0, 0.0]
    assert [BetaSchedule("constant", 3, value=1.0)(i) for i in range(3)] == [1.0, 1.0, 1.0]
    assert [BetaSchedule("linear", 3)(i) for i in range(3)] == [1.0, 0.5, 0.0]
    assert [BetaSchedule("exponential", 3, decay=0.5)(i) for i in range(3)] == [1.0, 0.5, 0.25]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"name": "cosine"}, "valid: constant, linear, exponential, first-round-only"),
        ({"value": 1.5, "name": "constant"}, r"beta_value must be in \[0, 1\]"),
        ({"rounds": 0}, "rounds must be at least 1"),
    ],
)
def test_bad_schedules(kwargs, message):
    with pytest.raises(ValueError, match=message):
        BetaSchedule(**kwargs)
