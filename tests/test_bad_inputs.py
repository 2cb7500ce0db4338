"""Bad inputs a hostile but fair user can hand the policy and its checkpoints, each refused with a
named error instead of an all-NaN chunk or a silently different model (issue: hardening).

    observations   absurd wrench / proprio values, integer images, a task the checkpoint never saw
    outputs        a non-finite chunk is an error, never returned
    checkpoints    flipped weight bytes, NaN statistics, an edited config field that changes what
                   the weights mean
    property       every observation gives either a ValueError or finite actions that the runtime's
                   safety layer keeps inside the workspace
"""

import json
import math
import shutil

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from safetensors.torch import load_file, save_file
from test_policy import make_obs, make_policy, save_policy

from fawam.data.normalize import DEFAULT_INPUT_LIMIT_SCALES, Normalizer, OutOfRangeError, Stats
from fawam.policies.checkpoint import FORMAT, CheckpointDamagedError, load_modules
from fawam.policies.fawam_policy import FawamPolicy, build_models
from fawam.policies.observation import NonFiniteOutputError
from fawam.runtime.robot import WrenchSample
from fawam.runtime.safety import SafetyConfig, SafetyLayer, check_chunk
from fawam.sim.env import ContactTaskEnv

torch.set_num_threads(1)
F64_MAX = np.finfo(np.float64).max


@pytest.fixture(scope="module")
def policy():
    return make_policy()


@pytest.fixture(scope="module")
def checkpoint(policy, tmp_path_factory):
    return save_policy(policy, tmp_path_factory.mktemp("ckpt") / "action")


def copy_of(checkpoint, tmp_path):
    return shutil.copytree(checkpoint, tmp_path / "copy")


# ---- observations ------------------------------------------------------------------------------

@pytest.mark.parametrize("key,value,label", [
    ("wrench", np.full((60, 6), 1e30), r"obs\['wrench'\]\[0, 0\] = 1e\+30"),
    ("proprio", np.full(12, F64_MAX), r"obs\['proprio'\]\[0\] = 1.798e\+308"),
])
def test_absurd_but_finite_wrench_or_proprio_is_refused_naming_the_input_and_the_range(policy, key, value, label):
    obs = make_obs()
    obs[key] = value
    policy.reset()
    with pytest.raises(OutOfRangeError, match=label + r" is outside the plausible range \[.*, .*\]"):
        policy.predict_chunk(obs)


def test_the_plausible_range_is_a_configurable_multiple_of_the_training_scale(policy):
    n = policy.normalizer
    center, scale = n.center_scale("wrench")
    x = np.tile(center, (60, 1))
    x[5, 2] = center[2] + 0.9 * DEFAULT_INPUT_LIMIT_SCALES * scale[2]       # inside: accepted
    n.check_plausible("wrench", x, DEFAULT_INPUT_LIMIT_SCALES, "w")
    x[5, 2] = center[2] + 1.1 * DEFAULT_INPUT_LIMIT_SCALES * scale[2]       # outside: refused
    with pytest.raises(OutOfRangeError, match=r"w\[5, 2\]"):
        n.check_plausible("wrench", x, DEFAULT_INPUT_LIMIT_SCALES, "w")
    n.check_plausible("wrench", x, 2 * DEFAULT_INPUT_LIMIT_SCALES, "w")     # a wider multiple takes it


def test_the_training_data_itself_is_never_refused():
    """Statistics of the synthetic store's episodes accept every frame and wrench sample of them."""
    from synthetic_store import synthetic_episode

    eps = [synthetic_episode("wipe_vase", i, seed) for i, seed in enumerate(range(6))]
    proprio = np.concatenate([e["streams"]["frames"]["proprio"] for e in eps])
    wrench = np.concatenate([e["streams"]["wrench"]["filtered"] for e in eps])
    for mode in ("mean_std", "quantile"):
        n = Normalizer({"proprio": Stats.of(proprio[::3]), "wrench": Stats.of(wrench[::3])}, mode=mode)
        n.check_plausible("proprio", proprio, DEFAULT_INPUT_LIMIT_SCALES, "proprio")
        n.check_plausible("wrench", wrench, DEFAULT_INPUT_LIMIT_SCALES, "wrench")


def test_int64_images_are_refused_not_taken_as_floats(policy):
    obs = make_obs()
    obs["images"]["front"] = obs["images"]["front"].astype(np.int64)
    with pytest.raises(ValueError, match=r"obs\['images'\]\['front'\] has dtype int64.*uint8.*float"):
        policy.predict_chunk(obs)


def test_float_images_in_the_unit_range_are_accepted(policy):
    obs = make_obs()
    obs["images"]["front"] = obs["images"]["front"].astype(np.float32) / 255.0
    policy.reset()
    assert np.all(np.isfinite(policy.predict_chunk(obs)[0]))


def test_a_task_the_checkpoint_was_not_trained_on_is_refused_naming_the_known_tasks(policy):
    obs = make_obs()
    obs["task"] = "pivot_box"                               # in the task vocabulary, not in the training data
    with pytest.raises(ValueError, match=r"obs\['task'\] 'pivot_box' is not a task this policy was trained on "
                                         r"\(\['erase_whiteboard'\]\)"):
        policy.predict_chunk(obs)
    obs["task"] = "erase_whiteboard"
    policy.reset()
    policy.predict_chunk(obs)


# ---- outputs -----------------------------------------------------------------------------------

def test_a_non_finite_chunk_is_an_error_never_returned(policy, monkeypatch):
    nan = torch.full((1, 8, 6), float("nan"))
    monkeypatch.setattr(policy.action, "sample", lambda *a, **k: (nan, torch.zeros(1, 8, 6)))
    policy.reset()
    with pytest.raises(NonFiniteOutputError, match="action chunk.*NaN or inf"):
        policy.predict_chunk(make_obs())
    monkeypatch.setattr(policy.action, "sample", lambda *a, **k: (torch.zeros(1, 8, 6), nan))
    with pytest.raises(NonFiniteOutputError, match="wrench chunk.*NaN or inf"):
        policy.predict_chunk(make_obs())


def test_with_the_range_check_switched_off_an_absurd_wrench_still_gives_no_nan_chunk(checkpoint):
    policy = FawamPolicy.from_pretrained(checkpoint, input_limit_scales=math.inf)
    obs = make_obs()
    obs["wrench"] = np.full((60, 6), 1e30)
    with pytest.raises(NonFiniteOutputError, match="contains NaN or inf"):
        policy.predict_chunk(obs)


# ---- checkpoints -------------------------------------------------------------------------------

def test_flipped_bytes_in_the_weights_are_refused_naming_the_file(checkpoint, tmp_path):
    path = copy_of(checkpoint, tmp_path)
    weights = path / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0x5A                                        # inside the last tensor's bytes; same size
    weights.write_bytes(bytes(data))
    with pytest.raises(CheckpointDamagedError, match=r"copy/model.safetensors is damaged: module '\w+' has id"):
        FawamPolicy.from_pretrained(path)


def test_a_nan_std_in_the_normaliser_is_refused_naming_the_quantity(checkpoint, tmp_path):
    path = copy_of(checkpoint, tmp_path)
    stats = json.loads((path / "normalizer.json").read_text())
    stats["stats"]["wrench"]["std"][2] = float("nan")
    (path / "normalizer.json").write_text(json.dumps(stats))
    with pytest.raises(ValueError, match=r"normalizer.json: statistics 'wrench': std\[2\] is NaN or inf"):
        FawamPolicy.from_pretrained(path)


def test_an_edited_normaliser_is_refused(checkpoint, tmp_path):
    path = copy_of(checkpoint, tmp_path)
    stats = json.loads((path / "normalizer.json").read_text())
    stats["stats"]["action"]["mean"][0] += 0.5
    (path / "normalizer.json").write_text(json.dumps(stats))
    with pytest.raises(CheckpointDamagedError, match=r"copy/normalizer.json differs from the statistics saved"):
        FawamPolicy.from_pretrained(path)


def test_an_edited_action_repr_is_refused(checkpoint, tmp_path):
    path = copy_of(checkpoint, tmp_path)
    cfg = json.loads((path / "config.json").read_text())
    cfg["windows"]["action_repr"] = "absolute"
    (path / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointDamagedError, match=r"copy/config.json was edited after saving: "
                                                     r"windows.action_repr: saved 'delta', now 'absolute'"):
        FawamPolicy.from_pretrained(path)


def test_a_checkpoint_written_before_the_config_record_still_loads(checkpoint, tmp_path):
    """Checkpoints of the previous writer (module ids in config.json, no config record in the
    weights' metadata) load, their weights still verified."""
    path = copy_of(checkpoint, tmp_path)
    tensors = load_file(str(path / "model.safetensors"))
    save_file(tensors, str(path / "model.safetensors"), metadata={"format": FORMAT})
    FawamPolicy.from_pretrained(path)
    bad = {k: (v + 1 if k == sorted(tensors)[0] else v) for k, v in tensors.items()}
    save_file(bad, str(path / "model.safetensors"), metadata={"format": FORMAT})
    with pytest.raises(CheckpointDamagedError, match="is damaged"):
        load_modules(path, build_models(make_policy().preset))


# ---- the property ------------------------------------------------------------------------------

LO, HI = ContactTaskEnv.workspace_lo, ContactTaskEnv.workspace_hi
values = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, 1.0, -1.0, 1e30, -1e30, F64_MAX, np.nan, np.inf]))
scales = st.sampled_from([0.0, 1e-3, 1.0, 10.0, 1e3, 1e30, F64_MAX])
images = st.sampled_from(["uint8", "int64", "float_unit", "float_out", "bool"])


def _image(kind, base):
    return {"uint8": base, "int64": base.astype(np.int64), "float_unit": base.astype(np.float32) / 255.0,
            "float_out": base.astype(np.float32), "bool": base > 127}[kind]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(w_scale=scales, w_value=values, q_scale=scales, q_value=values, image=images,
       dtype=st.sampled_from([np.float32, np.float64]), task=st.sampled_from([None, "erase_whiteboard", "wipe_vase"]))
def test_every_observation_gives_a_value_error_or_finite_actions_inside_the_workspace(
        policy, w_scale, w_value, q_scale, q_value, image, dtype, task):
    obs = make_obs()
    with np.errstate(over="ignore", invalid="ignore"):
        obs["wrench"] = (obs["wrench"].astype(np.float64) * w_scale).astype(dtype)
        obs["wrench"][7, 2] = w_value
        obs["proprio"] = (obs["proprio"].astype(np.float64) * q_scale).astype(dtype)
        obs["proprio"][3] = q_value
    obs["images"]["wrist"] = _image(image, obs["images"]["wrist"])
    if task is not None:
        obs["task"] = task
    policy.reset()
    try:
        actions, wrench = policy.predict_chunk(obs)
    except ValueError as e:
        event(f"refused: {type(e).__name__}")
        return
    event("accepted")
    assert np.all(np.isfinite(actions)) and (wrench is None or np.all(np.isfinite(wrench)))
    a, w, problem = check_chunk(actions, wrench)
    assert problem is None
    layer = SafetyLayer(SafetyConfig(), LO, HI)
    layer.ingest(WrenchSample(0.0, np.zeros(6), np.zeros(6), np.asarray(obs["proprio"], np.float64)))
    for k, target in enumerate(a):
        cmd = layer.filter(target, now_s=0.001 * k)
        assert cmd is not None and np.all(cmd >= LO) and np.all(cmd <= HI)
