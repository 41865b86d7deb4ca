import pytest

from nwm_core.data import splits
from nwm_core.data.sources import DataSource
from nwm_core.errors import NwmError


def test_train_and_held_out_names_partition_each_real_dataset(shared_data):
    for folder, train, held_out in ((splits.GO_STANFORD, splits.GO_STANFORD_TRAIN, splits.GO_STANFORD_HELD_OUT),
                                    (splits.GO2, splits.GO2_TRAIN, splits.GO2_HELD_OUT)):
        assert folder.parent == shared_data and not set(train) & set(held_out)
        assert set(train) | set(held_out) == {p.name for p in folder.iterdir() if p.is_dir()}


def test_specs_are_optional_real_sources_and_disjoint_synthetic_seed_ranges():
    train, held_out, probe = (list(map(DataSource.parse, f())) for f in
                              (splits.train_sources, splits.eval_sources, splits.probe_sources))
    assert all(s.optional for s in train + held_out + probe if s.kind == "gnm")
    assert [s.rate_hz for s in held_out if s.name == "go2"] == [splits.GO2_RATE_HZ]
    synthetic = [s for s in train + held_out + probe if s.kind == "synth"]
    ranges = sorted((int(first), int(first) + int(count))
                    for count, first, _ in (s.where.split("@") for s in synthetic))
    assert all(end <= start for (_, end), (start, _) in zip(ranges, ranges[1:]))
    seeds = [splits.TRAIN_SEED, splits.SERVING_SEED, splits.EVAL_SEED, splits.COUNTERFACTUAL_SEED, splits.PROBE_SEED,
             splits.NAV_SEED]
    assert seeds == sorted(set(seeds))


def test_each_adoption_round_has_worlds_of_its_own_after_every_other_range():
    firsts = [splits.adoption_seed(r) for r in range(splits.ADOPTION_ROUNDS)]
    assert firsts[0] == splits.ADOPTION_SEED > splits.CONFIRM_SEED
    assert all(b - a == splits.ADOPTION_ROUND_WORLDS for a, b in zip(firsts, firsts[1:]))
    for wrong in (-1, splits.ADOPTION_ROUNDS):
        with pytest.raises(NwmError, match=f"adoption round {wrong} is outside"):
            splits.adoption_seed(wrong)
