"""A policy file is data: loading one runs no code from it, and every broken file fails
with one ValueError naming it. A user's run folder loads as it is."""

import base64
import json
import os
import shutil
import zipfile
from pathlib import Path

import cloudpickle
import numpy as np
import pytest
import torch

import uam
from uam_baselines.controllers.learned import load_centralized, load_decentralized
from uam_baselines.controllers.registry import PRETRAINED, make_controller, policy_label
from uam_baselines.learn.ppo_centralized import CentralizedConfig, make_vec_env, train_centralized
from uam_baselines.policies.policy_io import load_model_for_resume, policy_spec

TINY = dict(total_timesteps=1024, n_steps=256, eval_freq=512, eval_episodes=2, checkpoint_freq=512, n_envs=1)


class Payload:
    """Unpickling this runs ``touch <marker>``: what a shared zip can hide in its ``data``."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch '{self.marker}'",))


def serialized(obj) -> dict:
    """An SB3 ``":serialized:"`` entry holding ``obj`` (SB3's own encoding: base64 cloudpickle)."""
    return {":type:": "<class 'abc.ABCMeta'>", ":serialized:": base64.b64encode(cloudpickle.dumps(obj)).decode()}


def rewrite(src: Path, dst: Path, edit) -> Path:
    """Copy a zip member by member; ``edit(name, bytes)`` returns new bytes, or None to drop it."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            raw = edit(info.filename, zin.read(info))
            if raw is not None:
                zout.writestr(info.filename, raw)
    return dst


def tamper_data(marker: Path, keys=("policy_class", "policy_kwargs", "observation_space", "lr_schedule")):
    def edit(name, raw):
        if name != "data":
            return raw
        data = json.loads(raw)
        for k in keys:
            data[k] = serialized(Payload(marker))
        return json.dumps(data).encode()

    return edit


def shipped_copy(tmp_path: Path, stem: str, name: str | None = None, edit=None, card=None) -> Path:
    """A shipped policy copied into tmp_path (zip edited, card beside it edited)."""
    dst = tmp_path / f"{name or stem}.zip"
    if edit is None:
        shutil.copy(PRETRAINED / f"{stem}.zip", dst)
    else:
        rewrite(PRETRAINED / f"{stem}.zip", dst, edit)
    c = json.loads((PRETRAINED / f"{stem}.json").read_text())
    if card is not None:
        c = card(c)
    dst.with_suffix(".json").write_text(json.dumps(c))
    return dst


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A user's run folder, made by a tiny real training."""
    out = tmp_path_factory.mktemp("runs") / "ppo_seed3"
    train_centralized(CentralizedConfig(**TINY), out, progress_bar=False)
    return out


# -- A: no code runs -------------------------------------------------------------------


@pytest.mark.parametrize("stem", ["ppo", "ppo_masked", "d2mav_a"])
def test_tampered_data_member_runs_nothing(tmp_path, stem):
    marker = tmp_path / "MARKER"
    path = shipped_copy(tmp_path, stem, "shared", edit=tamper_data(marker))
    ctl = make_controller(str(path))
    assert not marker.exists(), "loading the policy ran code from its data member"
    assert ctl.name == "shared"
    if ctl.kind == "centralized":
        env = uam.CentralizedMergeEnv()
        obs, _ = env.reset(seed=1)
        assert ctl.act(obs[None], env.action_masks()[None]).shape == (1,)
    else:
        env = uam.MergeParallelEnv(**ctl.env_kwargs)
        obs, _ = env.reset(seed=1)
        assert ctl.act(np.stack(list(obs.values()))).shape == (len(obs),)
    assert not marker.exists()
    # control: the payload is live -- SB3's own decoding of that data member runs it
    from stable_baselines3.common.save_util import json_to_data

    with zipfile.ZipFile(path) as zf:
        json_to_data(zf.read("data").decode())
    assert marker.exists()


def test_pickled_code_in_the_weights_is_refused(tmp_path):
    marker = tmp_path / "MARKER"

    def edit(name, raw):
        if name != "policy.pth":
            return raw
        import io

        buf = io.BytesIO()
        torch.save({"action_net.weight": Payload(marker)}, buf)
        return buf.getvalue()

    path = shipped_copy(tmp_path, "ppo", "evil", edit=edit)
    with pytest.raises(ValueError, match=rf"policy {path} member 'policy.pth' is not a plain tensor file"):
        make_controller(str(path))
    assert not marker.exists()


def _drop(member):
    return lambda name, raw: None if name == member else raw


def _set_card(**fields):
    return lambda c: {**c, **fields}


def _del_card(*keys):
    def f(c):
        c = json.loads(json.dumps(c))
        for k in keys:
            d = c
            *head, last = k.split(".")
            for h in head:
                d = d[h]
            del d[last]
        return c

    return f


def _nan_weights(name, raw):
    if name != "policy.pth":
        return raw
    import io

    sd = torch.load(io.BytesIO(raw), weights_only=True)
    sd["action_net.bias"][0] = float("nan")
    buf = io.BytesIO()
    torch.save(sd, buf)
    return buf.getvalue()


BROKEN = [
    # (shipped stem, zip edit, card edit, message)
    ("ppo", _drop("policy.pth"), None, r"has no member 'policy.pth'"),
    ("ppo", _nan_weights, None, r"action_net.bias holds NaN or inf"),
    (
        "ppo",
        None,
        _set_card(recipe={**json.loads((PRETRAINED / "ppo.json").read_text())["recipe"], "net_arch": [32]}),
        r"does not match the policy its card .* describes .*mlp_extractor.policy_net.0.weight has shape \(64, 30\), "
        r"expected \(32, 30\)",
    ),
    ("ppo", None, _set_card(n_aircraft=5, observation_shape=[15], n_actions=11), r"does not match .* has shape"),
    ("ppo", None, _set_card(algorithm="MaskablePPO"), r"field 'recipe.masked' must be True"),
    ("ppo", None, _set_card(algorithm="DQN"), r"field 'algorithm' must be one of \['PPO', 'MaskablePPO'\]"),
    ("ppo", None, _set_card(n_aircraft="ten"), r"field 'n_aircraft' must be an integer in 1..1000; got 'ten'"),
    ("ppo", None, _set_card(n_aircraft=True), r"field 'n_aircraft' must be an integer in 1..1000; got True"),
    ("ppo", None, _set_card(n_aircraft=10**9), r"field 'n_aircraft' must be an integer in 1..1000; got 1000000000"),
    (
        "ppo",
        None,
        _set_card(policy={"net_arch": {"pi": [10**6], "vf": [64]}}),
        r"field 'policy.net_arch.pi' must be a list of at most 16 layer widths in 1..4096",
    ),
    ("ppo", None, _set_card(observation_shape=[31]), r"field 'observation_shape' must be \[30\]"),
    ("ppo", None, _del_card("recipe.net_arch"), r"has no field 'recipe.net_arch'"),
    ("ppo", None, _set_card(policy={"net_arch": [64, 64]}), r"field 'policy.net_arch' must be an object"),
    (
        "ppo",
        None,
        _set_card(policy={"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation": "gelu"}),
        r"field 'policy.activation' must be one of",
    ),
    (
        "ppo",
        None,
        _set_card(policy={"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "features_extractor": {"class": "os.system"}}),
        r"field 'policy.features_extractor' must be null or an object with 'class' one of "
        r"\['IntruderAttention', 'SlotAttention', 'SlotEquivariant'\]",
    ),
    ("ppo", None, _set_card(kind="banana"), r"policy card .* must have kind 'centralized' or 'decentralized'"),
    ("d2ma", None, _set_card(attention=True), r"does not match .*features extractor IntruderAttention"),
    ("d2ma", None, _set_card(k_intruders=3, observation_shape=[19]), r"has shape \(64, 24\), expected \(64, 19\)"),
    ("d2ma", None, _del_card("attention"), r"has no field 'attention'"),
    ("d2mav_a", None, _set_card(attention="yes"), r"field 'attention' must be true or false"),
]


@pytest.mark.parametrize("stem, edit, card, message", BROKEN, ids=[b[3][:40] for b in BROKEN])
def test_broken_policy_file_fails_naming_it(tmp_path, stem, edit, card, message):
    path = shipped_copy(tmp_path, stem, "mine", edit=edit, card=card)
    with pytest.raises(ValueError, match=message) as e:
        make_controller(str(path))
    assert str(path) in str(e.value) or str(path.with_suffix(".json")) in str(e.value)


@pytest.mark.parametrize("cut", [0.5, 0.9, 0.999])
def test_truncated_zip_fails_naming_it(tmp_path, cut):
    raw = (PRETRAINED / "ppo.zip").read_bytes()
    path = shipped_copy(tmp_path, "ppo", "cut")
    path.write_bytes(raw[: int(len(raw) * cut)])
    with pytest.raises(ValueError, match=rf"^policy {path} is not a readable zip archive \(truncated or corrupt"):
        make_controller(str(path))


def test_not_a_zip_and_corrupt_member_fail_naming_it(tmp_path):
    path = shipped_copy(tmp_path, "ppo", "junk")
    path.write_bytes(b"PK\x03\x04" + os.urandom(2000))
    with pytest.raises(ValueError, match=rf"^policy {path} is not a readable zip archive"):
        make_controller(str(path))
    # a zip whose policy.pth bytes are flipped: CRC or torch refuses it, naming the file
    raw = bytearray((PRETRAINED / "ppo.zip").read_bytes())
    with zipfile.ZipFile(PRETRAINED / "ppo.zip") as zf:
        info = zf.getinfo("policy.pth")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    for i in range(start + 100, start + 200):
        raw[i] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=rf"^policy {path} "):
        make_controller(str(path))


def test_card_that_is_not_json_fails_naming_it(tmp_path):
    path = shipped_copy(tmp_path, "ppo", "mine")
    path.with_suffix(".json").write_text("{not json")
    with pytest.raises(ValueError, match=rf"^policy card {path.with_suffix('.json')} is not a readable JSON file"):
        make_controller(str(path))
    path.with_suffix(".json").write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"must be a JSON object; got list"):
        make_controller(str(path))


def test_card_of_the_wrong_kind_fails_naming_it(tmp_path):
    path = shipped_copy(tmp_path, "ppo", "mine")
    with pytest.raises(ValueError, match=rf"^policy card {path.with_suffix('.json')} must have kind 'decentralized'"):
        load_decentralized(path)
    path = shipped_copy(tmp_path, "d2ma", "theirs")
    with pytest.raises(ValueError, match=rf"^policy card {path.with_suffix('.json')} must have kind 'centralized'"):
        load_centralized(path)


def test_shipped_cards_derive_the_architecture_new_cards_state_it(tmp_path):
    old = json.loads((PRETRAINED / "d2mav_a.json").read_text())
    spec = policy_spec(old, "d2mav_a.json")
    assert spec.net_arch == {"pi": [64, 64], "vf": [64, 64]} and spec.activation == "tanh"
    assert spec.features_extractor == {"class": "IntruderAttention", "embed": 32, "heads": 2}
    entry = {
        "net_arch": {"pi": [64, 64], "vf": [64, 64]},
        "activation": "tanh",
        "ortho_init": True,
        "features_extractor": {"class": "IntruderAttention", "embed": 32, "heads": 2},
    }
    path = shipped_copy(tmp_path, "d2mav_a", "stated", card=lambda c: {**c, "policy": entry, "recipe": {}})
    a, b = make_controller("d2mav-a"), make_controller(str(path))
    obs = np.stack([uam.MergeParallelEnv(k_intruders=9).observation_space("").sample() for _ in range(200)])
    assert np.array_equal(a.act(obs), b.act(obs))


# -- B: a user's own policy --------------------------------------------------------------


def test_run_folder_models_and_checkpoints_load_with_the_runs_card(run):
    card = json.loads((run / "card.json").read_text())
    assert card["policy"] == {
        "net_arch": {"pi": [64, 64], "vf": [64, 64]},
        "activation": "tanh",
        "ortho_init": True,
        "features_extractor": None,
    }
    assert not (run / "best_model.json").exists()
    for rel, label in [
        ("best_model.zip", "ppo_seed3"),
        ("final_model.zip", "ppo_seed3@final"),
        ("checkpoints/ckpt_512_steps.zip", "ppo_seed3@ckpt_512"),
    ]:
        ctl = make_controller(str(run / rel))
        assert ctl.kind == "centralized" and ctl.name == label and ctl.n_aircraft == 10
        env = uam.CentralizedMergeEnv()
        obs, _ = env.reset(seed=0)
        assert ctl.act(obs[None], env.action_masks()[None]).shape == (1,)


def test_policy_label():
    assert policy_label("runs/ppo_seed3/best_model.zip") == "ppo_seed3"
    assert policy_label(Path("runs/ppo_seed3/final_model.zip")) == "ppo_seed3@final"
    assert policy_label("runs/ppo_seed3/checkpoints/ckpt_4096_steps.zip") == "ppo_seed3@ckpt_4096"
    assert policy_label("baselines/uam_baselines/pretrained/ppo_masked.zip") == "ppo_masked"
    assert policy_label("elsewhere/ckpt_4096_steps.zip") == "ckpt_4096_steps"
    assert policy_label("shared.zip") == "shared"


def test_missing_file_and_missing_card_fail_naming_what_was_looked_for(tmp_path):
    with pytest.raises(ValueError, match=rf"^policy {tmp_path / 'nowhere.zip'} does not exist"):
        make_controller(str(tmp_path / "nowhere.zip"))
    with pytest.raises(ValueError, match=r"^controller must be one of .* or a path to a policy .zip; got 'nobody'"):
        make_controller("nobody")
    (tmp_path / "ckpts" / "checkpoints").mkdir(parents=True)
    for zip_path in (tmp_path / "lonely.zip", tmp_path / "ckpts" / "checkpoints" / "ckpt_8_steps.zip"):
        shutil.copy(PRETRAINED / "ppo.zip", zip_path)
        with pytest.raises(ValueError) as e:
            make_controller(str(zip_path))
        msg = str(e.value)
        assert msg.startswith(f"policy {zip_path} has no policy card: looked for {zip_path.with_suffix('.json')}")
        assert str(zip_path.parent / "card.json") in msg
    assert str(tmp_path / "ckpts" / "card.json") in msg


# -- resuming someone else's run -----------------------------------------------------------


def _resume(run, path=None, **over):
    from stable_baselines3 import PPO

    cfg = CentralizedConfig(**{**TINY, **over})
    card = json.loads((run / "card.json").read_text())
    return load_model_for_resume(
        PPO, path or run / "checkpoints" / "ckpt_512_steps.zip", card, make_vec_env(cfg), cfg.ppo_kwargs()
    )


def test_resume_loads_weights_optimizer_and_counters_as_data(run):
    from stable_baselines3 import PPO

    model = _resume(run)
    ref = PPO.load(run / "checkpoints" / "ckpt_512_steps.zip", device="cpu")  # our own file, for reference
    assert model.num_timesteps == ref.num_timesteps == 512
    assert model._n_updates == ref._n_updates > 0
    a, b = model.policy.state_dict(), ref.policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    oa, ob = model.policy.optimizer.state_dict(), ref.policy.optimizer.state_dict()
    assert oa["param_groups"] == ob["param_groups"]
    for i, st in oa["state"].items():
        for k, v in st.items():
            assert torch.equal(v, ob["state"][i][k]) if torch.is_tensor(v) else v == ob["state"][i][k]
    model.learn(total_timesteps=256, reset_num_timesteps=False)
    assert model.num_timesteps == 768


def test_resume_runs_no_code_from_a_tampered_checkpoint(run, tmp_path):
    marker = tmp_path / "MARKER"
    keys = ("policy_class", "policy_kwargs", "observation_space", "action_space", "lr_schedule", "_last_obs")
    path = rewrite(
        run / "checkpoints" / "ckpt_512_steps.zip", tmp_path / "ckpt_512_steps.zip", tamper_data(marker, keys)
    )
    model = _resume(run, path)
    assert model.num_timesteps == 512 and not marker.exists()


def _counters(**values):
    def edit(name, raw):
        if name != "data":
            return raw
        return json.dumps({**json.loads(raw), **values}).encode()

    return edit


@pytest.mark.parametrize(
    "edit, over, message",
    [
        (None, {}, r"is not a readable zip archive \(truncated or corrupt"),
        (_drop("policy.optimizer.pth"), {}, r"has no member 'policy.optimizer.pth'"),
        (_drop("data"), {}, r"has no member 'data'"),
        (_counters(num_timesteps=serialized(12)), {}, r"field 'num_timesteps' must be an integer >= 0"),
        (_counters(_n_updates=-1), {}, r"field '_n_updates' must be an integer >= 0; got -1"),
        (_counters(num_timesteps=5.5), {}, r"field 'num_timesteps' must be an integer >= 0; got 5.5"),
        (lambda n, r: r, {"net_arch": [32, 32]}, r"does not match the model the run's recipe builds"),
    ],
    ids=["truncated", "no-optimizer", "no-data", "serialized-counter", "negative", "float", "other-arch"],
)
def test_resume_from_a_broken_checkpoint_fails_naming_it(run, tmp_path, edit, over, message):
    src = run / "checkpoints" / "ckpt_512_steps.zip"
    path = tmp_path / "ckpt_512_steps.zip"
    if edit is None:
        path.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    else:
        rewrite(src, path, edit)
    with pytest.raises(ValueError, match=message) as e:
        _resume(run, path, **over)
    assert str(path) in str(e.value)


def test_resume_with_another_algorithm_fails_clearly(run):
    from sb3_contrib import MaskablePPO

    cfg = CentralizedConfig(**TINY, masked=True)
    card = json.loads((run / "card.json").read_text())
    with pytest.raises(ValueError, match=r"card says algorithm 'PPO', but resuming with MaskablePPO"):
        load_model_for_resume(
            MaskablePPO, run / "checkpoints" / "ckpt_512_steps.zip", card, make_vec_env(cfg), cfg.ppo_kwargs()
        )


def test_loading_leaves_the_callers_random_stream_alone():
    torch.manual_seed(0)
    a = torch.rand(3)
    torch.manual_seed(0)
    make_controller("d2mav-a")
    assert torch.equal(torch.rand(3), a)
