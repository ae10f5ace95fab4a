"""Training: loss falls, same seed gives the same curve, outputs beside the checkpoint, clear errors."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from eta_bench.agents import eta
from eta_bench.train import SyntheticDemos, TrainError, lr_factor, pretrain_encoder, train


def _cfg(name, **kw):
    return eta.tiny(eta.load_config(name), **{"epochs": 2, "samples_per_epoch": 32, **kw})


def _losses(csv_path):
    with open(csv_path) as f:
        return [float(r["loss"]) for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    out = tmp_path_factory.mktemp("agents")
    path = pretrain_encoder(SyntheticDemos(32), out_dir=out, progress=False, config=_cfg("encoder"))
    return out, path


def test_pretrained_encoder_and_its_outputs(pretrained):
    out, path = pretrained
    assert path == out / "encoder_pretrained.pt"
    for suffix in (".loss.csv", ".loss.png", ".config.json"):
        assert (out / f"encoder_pretrained{suffix}").is_file()


def test_async_trains_from_the_pretrained_encoder_and_its_loss_falls(pretrained):
    out, _ = pretrained
    cfg = _cfg("async", epochs=6, lr=2e-3, lr_encoder=1e-3)
    ckpt = train("async", SyntheticDemos(32), out_dir=out, progress=False, config=cfg)
    assert ckpt == out / "async.pt"
    loss = _losses(out / "async.loss.csv")
    assert len(loss) == 24
    assert sum(loss[-4:]) < 0.75 * sum(loss[:4])
    saved = json.loads((out / "async.config.json").read_text())
    assert saved["config"]["model"]["features"] == "async" and saved["run"]["steps"] == 24
    sd = torch.load(ckpt, weights_only=True)["state_dict"]
    assert all(v.dtype == torch.float16 for v in sd.values() if v.is_floating_point())
    agent = eta.make_agent("async", cfg, checkpoint=ckpt)  # loads back
    for obs in eta.synthetic_observations(3):
        agent.act(obs)
    agent.close()


class _OtherExpertPlan(SyntheticDemos):
    """The same samples with another expert plan of t - delta."""

    def __getitem__(self, i):
        d = super().__getitem__(i)
        d["waypoints_past"] = d["waypoints_past"].flip(1) * 3.0 + 1.0
        d["path_past"] = -d["path_past"]
        return d


def test_forecaster_conditions_on_its_own_past_predictions_not_the_experts_plan(pretrained, tmp_path):
    _, enc = pretrained
    curves = {}
    for mode in ("predicted", "expert"):
        for name, data in (("same", SyntheticDemos(32)), ("other", _OtherExpertPlan(32))):
            out = tmp_path / f"{mode}_{name}"
            train("async", data, out_dir=out, progress=False, seed=1, encoder_init=enc,
                  config=_cfg("async", epochs=3, past_action=mode))
            curves[mode, name] = _losses(out / "async.loss.csv")
            run = json.loads((out / "async.config.json").read_text())["run"]
            assert run["past_action"] == mode
    # predicted: the expert's plan of t - delta never reaches the model
    assert curves["predicted", "same"] == curves["predicted", "other"]
    # expert: it does (so the comparison above can fail)
    assert curves["expert", "same"] != curves["expert", "other"]
    # the first steps read the prior, later ones the predictions made meanwhile
    assert 0.2 < json.loads((tmp_path / "predicted_same" / "async.config.json").read_text())[
        "run"]["past_action_predicted_share"] < 1.0


class _OtherSpeed(SyntheticDemos):
    """The same samples with another current speed."""

    def __getitem__(self, i):
        d = super().__getitem__(i)
        d["speed"] = d["speed"] * 0.5 + 3.0
        return d


def test_speed_dropout_one_hides_the_speed_from_the_action_model(tmp_path):
    curves = {}
    for p in (1.0, 0.0):
        for name, data in (("same", SyntheticDemos(32)), ("other", _OtherSpeed(32))):
            out = tmp_path / f"{p}_{name}"
            train("base", data, out_dir=out, progress=False, seed=1, encoder_init=None,
                  config=_cfg("base", epochs=2, speed_dropout=p))
            curves[p, name] = _losses(out / "base.loss.csv")
    assert curves[1.0, "same"] == curves[1.0, "other"]
    assert curves[0.0, "same"] != curves[0.0, "other"]  # without dropout the speed is read


def test_predicted_past_actions_replace_the_prior_once_made():
    from eta_bench.agents.models import prior_residuals
    from eta_bench.train import PastActions

    past = PastActions(4)
    batch = {"index": torch.tensor([0, 1]), "index_past": torch.tensor([0, 0]),
             "speed_past": torch.tensor([2.0, 4.0])}
    assert torch.equal(past.lookup(batch), prior_residuals(torch.tensor([2.0, 4.0])))
    made = torch.randn(2, 30, 2)
    past.store(torch.tensor([0, 3]), made)
    got = past.lookup({"index": torch.tensor([1, 2]), "index_past": torch.tensor([3, 2]),
                       "speed_past": torch.tensor([1.0, 1.0])})
    assert torch.equal(got[0], made[1]) and torch.equal(got[1], prior_residuals(torch.tensor([1.0]))[0])
    assert past.predicted_share() == 1 / 4


def test_same_seed_same_loss_curve(tmp_path):
    curves = []
    for run in range(2):
        train("mlp", SyntheticDemos(32), out_dir=tmp_path / str(run), progress=False, seed=3, config=_cfg("mlp"))
        curves.append(_losses(tmp_path / str(run) / "mlp.loss.csv"))
    assert curves[0] == curves[1]
    train("mlp", SyntheticDemos(32), out_dir=tmp_path / "other", progress=False, seed=4, config=_cfg("mlp"))
    assert _losses(tmp_path / "other" / "mlp.loss.csv") != curves[0]


def test_base_from_scratch_is_reproducible(tmp_path):
    curves = []
    for run in range(2):
        train("base", SyntheticDemos(16), out_dir=tmp_path / str(run), progress=False, seed=0,
              config=_cfg("base", epochs=1, samples_per_epoch=16), encoder_init=None)
        curves.append(_losses(tmp_path / str(run) / "base.loss.csv"))
    assert curves[0] == curves[1]


def test_missing_pretrained_encoder_is_a_clear_error(tmp_path):
    with pytest.raises(TrainError, match="encoder_pretrained.pt not found"):
        train("base", SyntheticDemos(16), out_dir=tmp_path, progress=False, config=_cfg("base"))


def test_pretrained_encoder_must_match_the_config(pretrained, tmp_path):
    out, path = pretrained
    cfg = eta.load_config("base")  # full-size encoder vs the tiny pre-trained one
    cfg = eta.tiny(cfg)
    import dataclasses
    wide = dataclasses.replace(cfg, model=dataclasses.replace(
        cfg.model, encoder=dataclasses.replace(cfg.model.encoder, dim=48)))
    with pytest.raises(eta.CheckpointError, match="encoder.dim"):
        train("base", SyntheticDemos(16), out_dir=tmp_path, progress=False, config=wide, encoder_init=path)


def test_variant_without_own_checkpoint_is_not_trained(tmp_path):
    with pytest.raises(TrainError, match="checkpoint of 'async'"):
        train("gt-forecast-test", SyntheticDemos(16), out_dir=tmp_path, progress=False)


def test_time_cap_stops_and_still_saves(tmp_path):
    ckpt = train("mlp", SyntheticDemos(32), out_dir=tmp_path, progress=False, max_minutes=1e-6,
                 config=_cfg("mlp"))
    assert ckpt.is_file() and len(_losses(tmp_path / "mlp.loss.csv")) == 1


def test_lr_schedule_warms_up_then_decays_and_restarts():
    f = [lr_factor(s, 10, 110, 0.05) for s in range(220)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert f[10] == pytest.approx(1.0) and f[109] < 0.1 and f[110] == pytest.approx(1.0)


def test_frozen_large_stays_pretrained_and_its_cache_matches(pretrained, tmp_path):
    from eta_bench.train import FrozenFeatures

    _, enc = pretrained
    ckpt = train("async", SyntheticDemos(16), out_dir=tmp_path, progress=False, encoder_init=enc,
                 config=_cfg("async", epochs=1, samples_per_epoch=16))
    sd = torch.load(ckpt, weights_only=True)["state_dict"]
    pre = torch.load(enc, weights_only=True)["state_dict"]
    assert all(torch.equal(sd[f"large.{k}"], v) for k, v in pre.items())  # not fine-tuned
    model = eta.build_model(_cfg("async")).eval()
    batch = torch.utils.data.default_collate([SyntheticDemos(4)[i] for i in range(4)])
    cache = FrozenFeatures(model, keep_patches=False, max_bytes=10**9)
    with torch.no_grad():
        direct = model.pool(model.encode_large(batch["image"]))
        first, again = cache(batch["image"], batch, "image"), cache(batch["image"], batch, "image")
    assert len(cache.cache) == 4 and torch.equal(first, again)
    assert torch.allclose(first, direct, atol=1e-2)


@pytest.fixture(scope="module")
def demo_folder(tmp_path_factory):
    from eta_bench.data.collect import collect

    out = tmp_path_factory.mktemp("demo") / "d"
    collect("smoke", str(out), agent="cruise", routes=["0046"], progress=False)
    return out


def test_feature_store_holds_the_frozen_encoders_tokens_and_is_reused(demo_folder, tmp_path):
    from eta_bench.agents.models import ViT
    from eta_bench.data.dataset import DemoDataset
    from eta_bench.train import FeatureStore

    cfg = _cfg("async", epochs=1, samples_per_epoch=16)
    enc = pretrain_encoder(demo_folder, out_dir=tmp_path, progress=False, config=_cfg("encoder", samples_per_epoch=8))
    store = FeatureStore.open_or_build(demo_folder, enc, cfg.model.encoder, phases=2, progress=False)
    ds = DemoDataset(demo_folder)
    kept = np.flatnonzero(store.row_of >= 0)
    assert 0 < len(kept) < len(ds)
    assert all(ds[int(i)]["index_past"] in set(kept.tolist()) for i in kept)  # pasts are kept too
    vit = ViT(cfg.model.encoder)
    vit.load_state_dict(eta.load_encoder_state(enc, cfg.model.encoder))
    small_vit = vit.truncated(cfg.model.encoder.small_depth).eval()
    idx = kept[[0, len(kept) // 2, -1]]
    batch = torch.utils.data.default_collate([ds[int(i)] for i in idx])
    with torch.no_grad():
        large, small = vit.eval()(batch["image"]), small_vit(batch["image"])
    assert torch.allclose(store.reader("large")(None, batch, "image"), large, atol=2e-2)
    assert torch.allclose(store.reader("small")(None, batch, "image"), small, atol=2e-2)
    assert not torch.allclose(large, small, atol=2e-2)
    data_file = store.meta_path.with_suffix(".f16")
    before = data_file.stat().st_mtime_ns
    again = FeatureStore.open_or_build(demo_folder, enc, cfg.model.encoder, phases=2, progress=False)
    assert data_file.stat().st_mtime_ns == before and again.meta_path == store.meta_path

    # a variant trained on the store: both encoders stay the pre-trained one, only heads train
    ckpt = train("async", demo_folder, out_dir=tmp_path, progress=False, config=cfg)
    run = json.loads((tmp_path / "async.config.json").read_text())["run"]
    assert run["feature_store"]["frames"] == len(kept)
    raw = torch.load(ckpt, weights_only=True)
    pre = torch.load(enc, weights_only=True)["state_dict"]
    assert {k.split(".", 1)[0] for k in raw["encoder_ref"]["keys"]} == {"large", "small"}
    assert not any(k.startswith(("large.", "small.")) for k in raw["state_dict"])  # all by reference
    full = eta.checkpoint_state(ckpt)
    assert all(torch.equal(full[f"large.{k}"], v) for k, v in pre.items())


@pytest.mark.slow
def test_training_feeds_the_forecaster_the_models_latest_prediction_of_t_minus_delta(pretrained, tmp_path,
                                                                                     monkeypatch):
    # At every step f_forecast must read, for each sample, the residuals the model itself last
    # predicted for that sample's t - delta frame (the prior while there is none), nothing else.
    from eta_bench.agents import models
    from eta_bench.agents.models import prior_residuals

    _, enc = pretrained
    steps = []
    losses, forecast = models.EtaModel.losses, models.EtaModel.forecast

    def recording_losses(self, batch, **kw):
        steps.append({"index": batch["index"].clone(), "index_past": batch["index_past"].clone(),
                      "speed_past": batch["speed_past"].clone()})
        out = losses(self, batch, **kw)
        steps[-1]["predicted"] = kw["predictions"]["residuals"].detach().clone()
        return out

    def recording_forecast(self, large_past, action_past, speed_past, tp_past):
        steps[-1]["fed"] = action_past.detach().clone()
        return forecast(self, large_past, action_past, speed_past, tp_past)

    monkeypatch.setattr(models.EtaModel, "losses", recording_losses)
    monkeypatch.setattr(models.EtaModel, "forecast", recording_forecast)
    train("async", SyntheticDemos(32), out_dir=tmp_path, progress=False, seed=1, encoder_init=enc,
          config=_cfg("async", epochs=3))
    latest: dict[int, list[torch.Tensor]] = {}  # sample index -> its predictions of the last step it was in
    from_predictions = 0
    for st in steps:
        for j, ip in enumerate(st["index_past"].tolist()):
            want = latest.get(ip) or [prior_residuals(st["speed_past"][j:j + 1])[0]]
            assert any(torch.allclose(st["fed"][j], w, atol=1e-6) for w in want), (len(steps), j)
            from_predictions += ip in latest
        step_preds: dict[int, list[torch.Tensor]] = {}
        for j, i in enumerate(st["index"].tolist()):
            step_preds.setdefault(i, []).append(st["predicted"][j])
        latest.update(step_preds)
    assert len(steps) == 12 and from_predictions > 0.3 * sum(len(st["index"]) for st in steps)


def test_frame_period_draws_only_the_frames_whose_images_it_keeps(demo_folder, tmp_path):
    from eta_bench.data.dataset import DemoDataset

    path = pretrain_encoder(demo_folder, out_dir=tmp_path, progress=False,
                            config=_cfg("encoder", epochs=1, samples_per_epoch=64, frame_period=5))
    run = json.loads(path.with_suffix(".config.json").read_text())["run"]
    offsets = [int(r["offset"]) for r in DemoDataset(demo_folder).rows]
    assert run["samples"] == len(offsets) > 20
    assert run["samples_drawn_from"] == sum(k % 5 == 0 for k in offsets)


def test_folders_train_as_one_and_frames_marked_not_ok_are_never_drawn(demo_folder, tmp_path):
    # The expert's demonstrations and its DART recoveries: two folders, one dataset; a sample's
    # store features are its own folder's, and frames whose labels a perturbation touched weigh 0.
    from eta_bench.data.collect import collect
    from eta_bench.data.dataset import DemoDataset, DemoFolders
    from eta_bench.train import FeatureStore, FeatureStores, open_dataset, sample_weights

    dart = tmp_path / "dart"
    collect("smoke", str(dart), agent="expert-dart", routes=["0046"], progress=False)
    one, two = DemoDataset(demo_folder), DemoDataset(dart)
    assert one.label_ok.all() and 0 < two.label_ok.sum() < len(two)
    both = open_dataset([demo_folder, dart], images=False)
    assert isinstance(both, DemoFolders) and len(both) == len(one) + len(two)
    j = len(one) + 7
    s = both[j]
    assert s["index"] == j and s["index_past"] == len(one) + two[7]["index_past"]
    assert torch.equal(s["waypoints"], two[7]["waypoints"])
    w = sample_weights(both)
    assert (w[len(one):][~two.label_ok] == 0).all() and (w[len(one):][two.label_ok] > 0).all()

    cfg = _cfg("async", epochs=1, samples_per_epoch=16)
    enc = pretrain_encoder(demo_folder, out_dir=tmp_path, progress=False, config=_cfg("encoder", samples_per_epoch=8))
    stores = FeatureStores([FeatureStore.open_or_build(d, enc, cfg.model.encoder, 2, progress=False)
                            for d in (demo_folder, dart)])
    kept = np.flatnonzero(stores.row_of[len(one):] >= 0)[[0, -1]]
    batch = torch.utils.data.default_collate([both[len(one) + int(k)] for k in kept] + [both[0]])
    alone = torch.utils.data.default_collate([two[int(k)] for k in kept])
    got = stores.reader("large")(None, batch, "image")
    assert torch.equal(got[:2], stores.stores[1].reader("large")(None, alone, "image"))
    assert torch.equal(got[2], stores.stores[0].reader("large")(None, {"index": [0]}, "image")[0])

    train("async", [demo_folder, dart], out_dir=tmp_path, progress=False, config=cfg)
    run = json.loads((tmp_path / "async.config.json").read_text())["run"]
    assert run["samples"] == len(both)
    ok_in_store = (stores.row_of >= 0) & both.label_ok
    assert run["samples_drawn_from"] == int(ok_in_store.sum())
    assert [d["frames"] for d in run["feature_store"]] == [int((s.row_of >= 0).sum()) for s in stores.stores]


def test_the_configs_bucket_weights_reach_the_sampler():
    from eta_bench.data import buckets as bk
    from eta_bench.train import bucket_overrides

    tc = _cfg("base", scratch_weight=2.0, hazard_weight=4.0).train
    f = np.zeros((4, len(bk.BUCKETS)), bool)
    for i, b in enumerate(("accel_from_scratch", "hazard_front", "swerving", "coasting")):
        f[i, bk.BUCKET_INDEX[b]] = True
    np.testing.assert_allclose(bk.frame_weights(f, "max", bucket_overrides(tc)), [2.0, 4.0, 4.0, 1.0])
    with pytest.raises(ValueError, match="hazard_weight"):
        _cfg("base", hazard_weight=-1.0)
