//! The pool diagnostic (`diag_every`, `diag_pool`, `diag_episodes`): the ground truth of a
//! round's screened pool, and with `diag_floor` the signal floor it is read against (the
//! module notes of `measure` say what each part measures and why nothing in training moves).
//!
//! A leaf beside the search state: a round of the state's (`state`) and a measurement round
//! (`measure`) both call it, and it names neither.

use crate::agent::Agent;
use crate::config::Config;
use crate::error::Result;
use crate::rng::Rng;
use crate::rollout::{self, Envs};
use crate::search::search_round::{arr, num, opt, Screened};
use crate::search::Subspace;
use std::time::Instant;

const DIAG_STREAM: u64 = 0x6469_6167_706f_6f6c; // "diagpool"
const FLOOR_STREAM: u64 = 0x666c_6f6f_7273_6564; // "floorsed"

/// The norms of the signal floor's perturbations.
pub(crate) const FLOOR_NORMS: [f64; 2] = [1e-6, 1e-4];

/// Roll out the first `diag_pool` screened candidates of `sc`: one episode on the round's
/// reset seed (the first of its common seeds; its length is kept as `single_steps`, since on
/// a task that terminates, whether that one episode ended early can decide its return) and,
/// with `diag_episodes` = E > 0, E episodes on fresh seeds shared by every candidate (and by
/// theta_base, for reference), each kept (`true_fresh`, n x E row-major: two halves of it are
/// two independent ground truths). With `diag_floor` = P > 0 also the signal floor (module
/// docs). Returns the JSON object for the round log.
#[allow(clippy::too_many_arguments)]
pub(crate) fn diagnostic(
    agent: &mut Agent,
    envs: &mut Envs<'_, '_>,
    cfg: &Config,
    basis: &Subspace,
    theta_base: &[f32],
    sc: &Screened,
    round_seed: u64,
    round_index: u64,
) -> Result<String> {
    let mut rng = Rng::stream(cfg.seed ^ DIAG_STREAM, round_index);
    let fresh = rng.next_u64() >> 1;
    let r = basis.rank();
    let n = (cfg.diag_pool as usize).min(sc.mean.len());
    let e = cfg.diag_episodes as u64;
    let t0 = Instant::now();
    let (mut single, mut single_steps, mut means, mut fresh_all) =
        (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n * e as usize));
    let mut steps_total = 0u64;
    let per_batch = 2 * envs.len();
    // Every episode counts as a diagnostic step once it has finished, also when a later
    // one fails (as one at a time).
    let mut run = |agent: &mut Agent, thetas: &[&[f32]], jobs: &[(usize, u64)]| -> Result<Vec<(f64, u64)>> {
        let batch = rollout::collect(envs.run(&agent.td3, thetas, jobs, false));
        agent.stats.diagnostic_env_steps += batch.steps;
        steps_total += batch.steps;
        Ok(batch.episodes?.iter().map(|ep| (ep.ret, ep.steps)).collect())
    };
    let mut base_mean = None;
    if e > 0 {
        let jobs: Vec<(usize, u64)> = (0..e).map(|k| (0, fresh.wrapping_add(k))).collect();
        base_mean = Some(returns(&run(agent, &[theta_base], &jobs)?).iter().sum::<f64>() / e as f64);
    }
    // The candidates a few per env at a time (their parameters are D floats each); per
    // candidate the round's seed, then the E fresh seeds.
    let mut thetas: Vec<Vec<f32>> = Vec::new();
    for zs in sc.candidates[..n * r].chunks(per_batch * r) {
        let m = zs.len() / r;
        thetas.resize_with(m, || vec![0.0f32; theta_base.len()]);
        for (z, theta) in zs.chunks_exact(r).zip(thetas.iter_mut()) {
            basis.apply(theta_base, z, theta)?;
        }
        let jobs: Vec<(usize, u64)> = (0..m)
            .flat_map(|k| std::iter::once((k, round_seed)).chain((0..e).map(move |j| (k, fresh.wrapping_add(j)))))
            .collect();
        let views: Vec<&[f32]> = thetas[..m].iter().map(|t| t.as_slice()).collect();
        let eps = run(agent, &views, &jobs)?;
        single_steps.extend(eps.iter().step_by(1 + e as usize).map(|ep| ep.1 as f64));
        let rets = returns(&eps);
        for k in 0..m {
            let per = &rets[k * (1 + e as usize)..(k + 1) * (1 + e as usize)];
            single.push(per[0]);
            if e > 0 {
                means.push(per[1..].iter().sum::<f64>() / e as f64);
                fresh_all.extend_from_slice(&per[1..]);
            }
        }
    }
    let floor =
        if cfg.diag_floor > 0 { floor(&mut run, agent, cfg, basis, theta_base, round_seed, round_index)? } else { "null".into() };
    Ok(format!(
        "{{\"iteration\":{},\"context_rows\":{},\"pool\":{n},\"episodes\":{e},\"fresh_seed\":{fresh},\
         \"candidates\":{},\"pred_mean\":{},\"pred_std\":{},\"true_single\":{},\"single_steps\":{},\"true_mean\":{},\"true_fresh\":{},\
         \"base_mean\":{},\"floor\":{floor},\"env_steps\":{steps_total},\"wall_s\":{:?}}}",
        sc.iteration,
        sc.context_rows,
        arr(&sc.candidates[..n * r]),
        arr(&sc.mean[..n]),
        sc.std.as_ref().map_or_else(|| "null".to_string(), |s| arr(&s[..n])),
        arr(&single),
        arr(&single_steps),
        if e > 0 { arr(&means) } else { "null".into() },
        if e > 0 { arr(&fresh_all) } else { "null".into() },
        opt(base_mean),
        t0.elapsed().as_secs_f64()
    ))
}

/// Runs a list of jobs (`(index into thetas, reset seed)`) and returns their episodes'
/// (return, steps), counting their steps as diagnostic steps.
type RunJobs<'a> = dyn FnMut(&mut Agent, &[&[f32]], &[(usize, u64)]) -> Result<Vec<(f64, u64)>> + 'a;

fn returns(episodes: &[(f64, u64)]) -> Vec<f64> {
    episodes.iter().map(|ep| ep.0).collect()
}

/// The signal floor (module docs) as a JSON object: `episodes` P, `base_single` (theta_base on
/// the round's seed), `base_fresh` (on P fresh seeds), `norms`, and per norm the P perturbed
/// returns on the round's seed (`perturbed`, one array per norm) and their realized norms.
fn floor(
    run: &mut RunJobs<'_>,
    agent: &mut Agent,
    cfg: &Config,
    basis: &Subspace,
    theta_base: &[f32],
    round_seed: u64,
    round_index: u64,
) -> Result<String> {
    let p = cfg.diag_floor as u64;
    let mut rng = Rng::stream(cfg.seed ^ FLOOR_STREAM, round_index);
    let fresh = rng.next_u64() >> 1;
    let base_single = run(agent, &[theta_base], &[(0, round_seed)])?[0].0;
    let jobs: Vec<(usize, u64)> = (0..p).map(|k| (0, fresh.wrapping_add(k))).collect();
    let base_fresh = returns(&run(agent, &[theta_base], &jobs)?);
    let r = basis.rank();
    let mut perturbed = Vec::new();
    let mut realized = Vec::new();
    for eps in FLOOR_NORMS {
        let mut thetas = Vec::with_capacity(p as usize);
        let mut norms = Vec::with_capacity(p as usize);
        for _ in 0..p {
            // A uniform direction on the sphere of radius eps in z (A is orthonormal: ||A z|| = eps).
            let mut z: Vec<f64> = (0..r).map(|_| rng.normal()).collect();
            let zn = z.iter().map(|v| v * v).sum::<f64>().sqrt().max(f64::MIN_POSITIVE);
            z.iter_mut().for_each(|v| *v *= eps / zn);
            let mut theta = vec![0.0f32; theta_base.len()];
            basis.apply(theta_base, &z, &mut theta)?;
            norms.push(theta.iter().zip(theta_base).map(|(a, b)| (*a as f64 - *b as f64).powi(2)).sum::<f64>().sqrt());
            thetas.push(theta);
        }
        let views: Vec<&[f32]> = thetas.iter().map(|t| t.as_slice()).collect();
        let jobs: Vec<(usize, u64)> = (0..p as usize).map(|k| (k, round_seed)).collect();
        perturbed.push(arr(&returns(&run(agent, &views, &jobs)?)));
        realized.push(arr(&norms));
    }
    Ok(format!(
        "{{\"episodes\":{p},\"fresh_seed\":{fresh},\"base_single\":{},\"base_fresh\":{},\"norms\":{},\"perturbed\":[{}],\
         \"realized_norm\":[{}]}}",
        num(base_single),
        arr(&base_fresh),
        arr(&FLOOR_NORMS),
        perturbed.join(","),
        realized.join(",")
    ))
}
