"""Closed loops plant <-> TFMS3Controller in SSP 1.0 packages, simulated by
fmpy.ssp.simulation.simulate_ssp (fixed-step Jacobi master, connectors start at 0.0).

- PointMass (known optimum): the controller trains for a budget, then acts; its act-phase
  returns are near the optimum and far better than the untrained policy's;
- HalfCheetah-v5 (MuJoCo): the loop runs, the controller's and the plant's episode returns
  agree bit for bit (the transitions it stored are the plant's), and in act mode every action
  is exactly tfms3_act of the observation it answers (no pairing off by one step).
"""
import json
import subprocess
import sys

import numpy as np
import pytest
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

from conftest import CONTROLLER, CONTROLLER_PM, CONTROLLER_PM_SEARCH, HALF_CHEETAH, POINT_MASS, ROOT, STAGE_DIR, require, restore_default_logger

H = 0.01  # communication step; one env step takes two (obs_seq / act_seq handshake)


def make_ssp(tmp_path, plant, controller, name):
    out = tmp_path / name
    subprocess.run([sys.executable, str(ROOT / "fmu" / "gen_ssp.py"), "--plant", require(plant),
                    "--controller", require(controller), "--out", str(out)], check=True, capture_output=True)
    return str(out)


def params(d):
    ps = ParameterSet(name="test")
    for k, v in d.items():
        p = Parameter(name=k)
        p.value = str(v)
        ps.parameters.append(p)
    return ps


def run(ssp, env_steps, values):
    restore_default_logger()
    return simulate_ssp(ssp, stop_time=(2 * env_steps + 3) * H, step_size=H, parameter_set=params(values))


def episode_ends(res, counter):
    """Row indices where `counter` (an episodes output) increments."""
    return np.nonzero(np.diff(res[counter]) > 0)[0] + 1


def returns_at(res, counter, value):
    return [float(res[value][i]) for i in episode_ends(res, counter)]


def test_ssd_is_valid_ssp(tmp_path):
    ssp = make_ssp(tmp_path, POINT_MASS, CONTROLLER_PM, "pm.ssp")
    ssd = read_ssd(ssp, validate=True)
    names = [c.name for c in ssd.system.elements]
    assert names == ["plant", "controller"]
    assert len(ssd.system.connections) == 5 + 2  # obs, reward, 2 flags, obs_seq / action, act_seq


def test_gen_ssp_refuses_mismatched_sizes(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "fmu" / "gen_ssp.py"), "--plant", require(HALF_CHEETAH),
                        "--controller", require(CONTROLLER_PM), "--out", str(tmp_path / "x.ssp")],
                       capture_output=True, text=True)
    assert r.returncode != 0 and "sizes differ" in r.stderr


# ---- the point mass: learning in the loop ------------------------------------------------

def _u01(state):
    mask = (1 << 64) - 1
    state = (state + 0x9E3779B97F4A7C15) & mask
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
    z ^= z >> 31
    return (z >> 11) / 9007199254740992.0


def point_mass_optimal_return(seed):
    """Return of the optimal policy (full speed toward 0) from the reset seed (envs/point_mass.h)."""
    x, ret = 2.0 * _u01(seed) - 1.0, 0.0
    for _ in range(50):
        x = min(2.0, max(-2.0, x + 0.1 * min(1.0, max(-1.0, -x / 0.1))))
        ret -= x * x
    return ret


PM_TRAIN = {"controller.start_steps": 500, "controller.batch_size": 64, "controller.lr_actor": 1e-3,
            "controller.lr_critic": 1e-3, "controller.buffer_size": 100000, "controller.seed": 2,
            "plant.seed": 500}


def act_phase_regret(res, plant_seed):
    """Mean (optimal - achieved) return over the episodes the controller finished while acting."""
    ends = episode_ends(res, "plant.episodes")
    # the controller reports an episode one communication step after the plant
    acting = [i for i in ends if res["controller.training"][min(i + 1, len(res) - 1)] == 0.0]
    regrets = []
    for i in acting:
        k = int(res["plant.episodes"][i]) - 1  # episode k is reset with seed + 1000003 k
        regrets.append(point_mass_optimal_return(plant_seed + 1000003 * k) - res["plant.episode_return"][i])
    return float(np.mean(regrets)), len(regrets)


def test_point_mass_closed_loop_learns(tmp_path):
    ssp = make_ssp(tmp_path, POINT_MASS, CONTROLLER_PM, "pm.ssp")
    untrained = run(make_ssp(tmp_path, POINT_MASS, CONTROLLER_PM, "pm.ssp"), 300, dict(PM_TRAIN, **{"controller.mode": 1}))
    trained = run(ssp, 2800, dict(PM_TRAIN, **{"controller.train_steps": 2500}))
    # The controller stored exactly the plant's transitions: same episode returns, bit for bit.
    for res in (untrained, trained):
        assert returns_at(res, "plant.episodes", "plant.episode_return") == \
            returns_at(res, "controller.episodes", "controller.last_episode_return")
    assert trained["controller.env_steps"][-1] == 2500  # 50 training episodes of 50 steps
    assert untrained["controller.env_steps"][-1] == 0
    r_untrained, n_u = act_phase_regret(untrained, 500)
    r_trained, n_t = act_phase_regret(trained, 500)
    print(f"point mass act-phase regret: untrained {r_untrained:.3f} ({n_u} episodes), "
          f"trained {r_trained:.3f} ({n_t} episodes)")
    assert n_u >= 5 and n_t >= 5
    assert r_trained < 0.25 * r_untrained
    assert r_trained < 0.5


def test_point_mass_closed_loop_searches_on_the_stream(tmp_path):
    """variant tfms3 in the controller FMU: streaming search rounds happen inside the FMU (no
    second environment), the round log is written, and the trained controller still beats
    the untrained one."""
    ssp = make_ssp(tmp_path, POINT_MASS, CONTROLLER_PM_SEARCH, "pm_search.ssp")
    log = CONTROLLER_PM_SEARCH.parent / "search.jsonl"  # the FMU's search_log start value (make/fmu.mk)
    log.unlink(missing_ok=True)
    search = {"controller.search_start": 1000, "controller.search_period": 500, "controller.subspace_rank": 4,
              "controller.context_size": 4, "controller.inner_iters": 2, "controller.candidates": 32}
    # 2500 training steps + 4 rounds of 6 candidate episodes of 50 steps.
    trained = run(ssp, 2500 + 4 * 6 * 50 + 300, dict(PM_TRAIN, **search, **{"controller.train_steps": 2500}))
    untrained = run(ssp, 300, dict(PM_TRAIN, **{"controller.mode": 1}))
    lines = [json.loads(l) for l in log.read_text().splitlines()]
    rounds = [l for l in lines if "skipped" not in l]
    assert len(rounds) == int(trained["controller.search_rounds"][-1]) >= 3
    assert all(l["search_mode"] == "stream" and l["rollouts"] == 6 for l in rounds)
    assert [l["env_step"] for l in rounds[:3]] == [1000, 1500, 2000]  # 50-step episodes end on them
    assert trained["controller.search_phase"].max() == 1.0
    # The controller's episodes are the plant's, candidates included, bit for bit.
    assert returns_at(trained, "plant.episodes", "plant.episode_return") == \
        returns_at(trained, "controller.episodes", "controller.last_episode_return")
    assert trained["controller.env_steps"][-1] == 2500
    r_untrained, _ = act_phase_regret(untrained, 500)
    r_trained, n_t = act_phase_regret(trained, 500)
    print(f"point mass with streaming search: act-phase regret untrained {r_untrained:.3f}, trained {r_trained:.3f}")
    assert n_t >= 3
    assert r_trained < 0.25 * r_untrained


# ---- HalfCheetah-v5 ------------------------------------------------------------------------

def test_half_cheetah_closed_loop_trains_then_acts(tmp_path):
    ssp = make_ssp(tmp_path, HALF_CHEETAH, CONTROLLER, "hc.ssp")
    res = run(ssp, 300, {"plant.max_episode_steps": 150, "plant.seed": 1, "controller.seed": 1,
                         "controller.start_steps": 50, "controller.batch_size": 32,
                         "controller.train_steps": 150})
    plant_returns = returns_at(res, "plant.episodes", "plant.episode_return")
    ctrl_returns = returns_at(res, "controller.episodes", "controller.last_episode_return")
    print("HalfCheetah episode returns (train, act):", plant_returns)
    assert len(plant_returns) == 2
    assert plant_returns == ctrl_returns
    assert res["controller.env_steps"][-1] == 150
    assert res["controller.training"][-1] == 0.0
    obs = np.stack([res[f"plant.obs[{i}]"] for i in range(17)], axis=1)
    assert np.all(np.isfinite(obs)) and np.ptp(obs[:, 8]) > 0.1  # the cheetah moved
    # handshake: the controller's act_seq trails the plant's obs_seq by at most one
    lag = res["plant.obs_seq"] - res["controller.act_seq"]
    assert set(np.unique(lag[2:])) <= {0.0, 1.0}
    assert res["plant.obs_seq"][-1] == 1 + 300 + 1  # reset obs, 300 steps, one reset in between


def test_half_cheetah_loop_pairs_each_action_with_its_observation(tfms3, tmp_path):
    """Act mode with a packaged checkpoint: action(act_seq = s) == tfms3_act(obs(obs_seq = s))."""
    ck = tmp_path / "agent.tfms3"
    agent = tfms3.agent_new(tfms3.config(seed=4, hidden_sizes="32"), 17, 6)
    try:
        tfms3.perturb_actor(agent, np.random.default_rng(4), 0.3)
        tfms3.save(agent, ck)
        packed = tmp_path / "TFMS3Controller.fmu"
        subprocess.run([sys.executable, str(ROOT / "fmu" / "gen_fmu.py"), "pack", "--dir",
                        str(STAGE_DIR / "TFMS3Controller_test"), "--out", str(packed), "--checkpoint", str(ck)],
                       check=True, capture_output=True)
        ssp = make_ssp(tmp_path, HALF_CHEETAH, packed, "hc_act.ssp")
        res = run(ssp, 60, {"plant.max_episode_steps": 40, "controller.mode": 1})
        obs_by_seq = {}
        for k in range(len(res)):
            s = res["plant.obs_seq"][k]
            obs_by_seq.setdefault(s, [res[f"plant.obs[{i}]"][k] for i in range(17)])
        checked = 0
        for k in range(1, len(res)):
            s = res["controller.act_seq"][k]
            if s == res["controller.act_seq"][k - 1] or s == 0:
                continue
            action = [res[f"controller.action[{j}]"][k] for j in range(6)]
            done = res["plant.terminated"][k - 1] or res["plant.truncated"][k - 1]
            expected = [0.0] * 6 if done else tfms3.act(agent, obs_by_seq[s], 6)
            assert action == expected, f"act_seq {s}"
            checked += 1
        assert checked >= 60
        assert res["plant.episodes"][-1] == 1 and res["controller.episodes"][-1] == 1
    finally:
        tfms3.free(agent)
