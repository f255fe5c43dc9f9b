"""The actor as a PyTorch nn.Sequential state dict (Agent.actor_state_dict) and its safetensors
export: a numpy forward always, torch when it is importable here or in the torch venv that
`make test-tch` sets up."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import tfms3
from conftest import point_mass_env

#: Asymmetric bounds and three layers, so that a wrong scaling or layer order shows.
LOW, HIGH = [-1.0, -2.0, 0.0], [1.0, 2.0, 10.0]
TORCH_VENV_PY = Path("/root/.cache/tfms3/torch-venv/bin/python")


def _agent(seed=1):
    a = tfms3.Agent(5, 3, LOW, HIGH, seed=seed, variant="td3", hidden_sizes=(16, 8))
    # Larger weights than the initialisation, so that ReLUs cut and tanh saturates somewhere.
    a.actor_params = np.random.default_rng(seed).normal(0.0, 0.6, a.actor_param_count)
    return a


def _numpy_actor(sd, mid, half, obs):
    x = np.asarray(obs, np.float32)
    n = len(sd) // 2
    for i in range(n):
        x = x @ sd[f"{2 * i}.weight"].T + sd[f"{2 * i}.bias"]
        x = np.maximum(x, 0) if i < n - 1 else np.tanh(x)
    return mid + half * x


def test_state_dict_layout_and_numpy_forward(tmp_path):
    with _agent() as a:
        sd = a.actor_state_dict()
        assert a.actor_layer_sizes == (5, 16, 8, 3)
        assert list(sd) == ["0.weight", "0.bias", "2.weight", "2.bias", "4.weight", "4.bias"]
        assert [v.shape for v in sd.values()] == [(16, 5), (16,), (8, 16), (8,), (3, 8), (3,)]
        assert all(v.dtype == np.float32 for v in sd.values())
        np.testing.assert_array_equal(np.concatenate([v.reshape(-1) for v in sd.values()]), a.actor_params)
        sd["0.weight"][0, 0] = 99.0
        assert a.actor_params[0] != 99.0, "copies, not views of the agent"
        mid, half = a.actor_action_scale()
        np.testing.assert_array_equal(mid, [0, 0, 5]) and np.testing.assert_array_equal(half, [1, 2, 5])
        obs = np.random.default_rng(0).normal(0, 2, (64, 5))
        ours = _numpy_actor(a.actor_state_dict(), mid, half, obs)
        acts = np.array([a.act(o) for o in obs])
        np.testing.assert_allclose(acts, ours, rtol=1e-5, atol=1e-5)
        assert (acts >= LOW).all() and (acts <= HIGH).all()
        a.save(tmp_path / "a.tfms3")
    with tfms3.Agent.load(tmp_path / "a.tfms3") as b:
        assert b.actor_layer_sizes == (5, 16, 8, 3)
        np.testing.assert_allclose(np.array([b.act(o) for o in obs]), ours, rtol=1e-5, atol=1e-5)


def test_state_dict_after_training():
    with tfms3.Agent(1, 1, -1.0, 1.0, seed=3, variant="td3", hidden_sizes=(8,), start_steps=50, batch_size=16) as a:
        a.train(point_mass_env(), 200)
        sd = a.actor_state_dict()
        assert list(sd) == ["0.weight", "0.bias", "2.weight", "2.bias"]
        obs = np.linspace(-1, 1, 11)[:, None]
        np.testing.assert_allclose(np.array([a.act(o) for o in obs]), _numpy_actor(sd, *a.actor_action_scale(), obs),
                                   rtol=1e-5, atol=1e-6)


def test_safetensors_export(tmp_path):
    st = pytest.importorskip("safetensors.numpy", reason="safetensors not installed: pip install 'tfms3[export]'")
    with _agent() as a:
        a.save_actor_safetensors(tmp_path / "actor.safetensors")
        loaded = st.load_file(str(tmp_path / "actor.safetensors"))
        sd = a.actor_state_dict()
        assert set(loaded) == set(sd) and all(np.array_equal(loaded[k], sd[k]) for k in sd)
        from safetensors import safe_open

        with safe_open(str(tmp_path / "actor.safetensors"), "np") as f:
            meta = f.metadata()
        assert json.loads(meta["layer_sizes"]) == [5, 16, 8, 3] and json.loads(meta["act_high"]) == HIGH


def test_safetensors_missing_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "safetensors", None)
    monkeypatch.setitem(sys.modules, "safetensors.numpy", None)
    with _agent() as a, pytest.raises(ImportError, match=r"pip install 'tfms3\[export\]'"):
        a.save_actor_safetensors(tmp_path / "actor.safetensors")


#: Run in an interpreter with torch: builds nn.Sequential(Linear, ReLU, ..., Linear, Tanh),
#: loads the state dict (and the safetensors file when safetensors is there too) and
#: compares the scaled output with agent.act.
TORCH_CHECK = textwrap.dedent("""
    import sys
    import numpy as np
    import torch
    from torch import nn
    import tfms3

    a = tfms3.Agent(5, 3, [-1.0, -2.0, 0.0], [1.0, 2.0, 10.0], seed=1, variant="td3", hidden_sizes=(16, 8))
    a.actor_params = np.random.default_rng(1).normal(0.0, 0.6, a.actor_param_count)
    sizes = a.actor_layer_sizes
    layers = []
    for i in range(len(sizes) - 1):
        layers += [nn.Linear(sizes[i], sizes[i + 1]), nn.ReLU()]
    net = nn.Sequential(*layers[:-1], nn.Tanh())
    net.load_state_dict({k: torch.from_numpy(v) for k, v in a.actor_state_dict().items()}, strict=True)
    nets = [net]
    if sys.argv[1:]:  # the safetensors file the test wrote with this agent's parameters
        try:
            from safetensors.torch import load_file
        except ImportError:
            # The format is an 8-byte header length, a JSON header, then raw little-endian data.
            import json

            def load_file(path):
                raw = open(path, "rb").read()
                n = int.from_bytes(raw[:8], "little")
                body = raw[8 + n:]
                tensors = {}
                for k, v in json.loads(raw[8:8 + n]).items():
                    if k != "__metadata__":
                        assert v["dtype"] == "F32", v
                        b0, b1 = v["data_offsets"]
                        tensors[k] = torch.frombuffer(bytearray(body[b0:b1]), dtype=torch.float32).reshape(v["shape"])
                return tensors
        net2 = nn.Sequential(*[nn.Linear(m.in_features, m.out_features) if isinstance(m, nn.Linear) else type(m)()
                               for m in net])
        net2.load_state_dict(load_file(sys.argv[1]), strict=True)
        nets.append(net2)
    mid, half = (torch.from_numpy(v) for v in a.actor_action_scale())
    obs = np.random.default_rng(0).normal(0, 2, (64, 5))
    want = np.array([a.act(o) for o in obs])
    for n in nets:
        with torch.no_grad():
            got = (mid + half * n(torch.from_numpy(obs.astype(np.float32)))).numpy()
        np.testing.assert_allclose(want, got, rtol=1e-5, atol=1e-5)
    print("ok", len(nets))
""")


@pytest.mark.slow  # importing torch takes 5-10 s; the check itself is instant
def test_state_dict_loads_into_torch_sequential(tmp_path):
    try:
        import torch  # noqa: F401

        py = sys.executable
    except ImportError:
        if not TORCH_VENV_PY.exists():
            pytest.skip(f"torch is not importable here and there is no {TORCH_VENV_PY} (make test-tch makes it)")
        # The trainer's venv ("min" mode of scripts/setup_libtorch.sh) holds libtorch for
        # cargo only: there `import torch` fails; make test-tch's "py" mode has it.
        probe = subprocess.run([str(TORCH_VENV_PY), "-c", "import numpy, torch"], capture_output=True, timeout=300)
        if probe.returncode != 0:
            pytest.skip(f"{TORCH_VENV_PY} cannot import torch and numpy (a libtorch-only venv; make test-tch adds them)")
        py = str(TORCH_VENV_PY)
    pkg = Path(tfms3.__file__).resolve().parent.parent
    tfms3._lib.lib()  # loaded, so that library_path() names the file this session tests
    env = {**os.environ, "PYTHONPATH": str(pkg), "TFMS3_LIB": tfms3.library_path()}
    args = []
    try:
        import safetensors  # noqa: F401

        with _agent() as a:  # the same agent as the script's
            a.save_actor_safetensors(tmp_path / "actor.safetensors")
        args = [str(tmp_path / "actor.safetensors")]
    except ImportError:
        pass
    r = subprocess.run([py, "-c", TORCH_CHECK, *args], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.split() == ["ok", str(1 + len(args))]
