"""llha_cli.verification: the verdict's features and the logistic model."""

import json

import numpy as np
import pytest

from llha_cli.verification import FEATURES, VerificationModel, load_verification_model, verification_features


def test_features_of_a_clean_and_a_chance_fit():
    n = 400
    logits = np.r_[np.full(200, 3.0), np.full(200, -3.0)]
    ratio = np.r_[np.full(200, 0.5), np.full(200, 0.95)]
    mutual = np.r_[np.ones(200, bool), np.zeros(200, bool)]
    kept = logits > 0
    good = verification_features(logits, ratio, mutual, kept, np.r_[np.ones(200, bool), np.zeros(200, bool)])
    chance = verification_features(logits, ratio, mutual, kept, np.r_[np.zeros(380, bool), np.ones(20, bool)])
    f = dict(zip(FEATURES, good))
    assert f["inliers_of_kept"] == 1.0 and f["inlier_ratio_test"] == 1.0 and f["inlier_mutual"] == 1.0
    assert np.isclose(f["log_inliers"], np.log1p(200)) and f["inlier_logit"] == 3.0
    g = dict(zip(FEATURES, chance))
    assert g["inlier_ratio_test"] == 0.0 and g["inlier_logit"] == -3.0 and len(good) == len(FEATURES)
    empty = verification_features(logits, ratio, mutual, kept, np.zeros(n, bool))
    assert np.all(np.isfinite(empty)) and empty[0] == 0.0


def test_model_round_trip_and_monotone_confidence(tmp_path):
    model = VerificationModel(weights=(2.0, 0, 0, 1.0, 0, 0), bias=0.0, mean=(0.0,) * 6, std=(1.0,) * 6,
                              threshold=0.5, fit={"command": "test"})  # fmt: skip
    path = tmp_path / "m.json"
    path.write_text(json.dumps(model.to_dict()))
    loaded = load_verification_model(str(path))
    assert loaded == model
    lo, hi = np.zeros(6), np.r_[3.0, 0, 0, 2.0, 0, 0]
    assert 0 <= model.confidence(lo) == 0.5 < model.confidence(hi) <= 1
    with np.errstate(all="raise"):  # extreme features saturate without an overflow
        assert model.confidence(np.full(6, -1e6)) < 1e-200 and model.confidence(np.full(6, 1e6)) == 1.0


def test_a_model_for_other_features_is_refused(tmp_path):
    d = VerificationModel((1.0,) * 6, 0.0, (0.0,) * 6, (1.0,) * 6, 0.5, {}).to_dict()
    d["features"] = ["inliers"]
    with pytest.raises(ValueError, match="features"):
        VerificationModel.from_dict(d)


def test_the_shipped_model_if_any_is_usable():
    model = load_verification_model()
    if model is None:
        pytest.skip("no verification model shipped: the inlier-count rule applies")
    assert len(model.weights) == len(FEATURES) and 0 < model.threshold < 1
    assert {"command", "held_out"} <= set(model.fit)
