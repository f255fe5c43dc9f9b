//! Search rounds on synthetic return functions of the parameters: no agent, no environment.

use tfms3::config::Variant;
use tfms3::ErrorKind::*;
use tfms3::error::{Error, Result};
use tfms3::rng::Rng;
use tfms3::search::{run_round, GpSurrogate, GradientHistory, SearchParams, Subspace, SubspaceMethod};

/// A random D x Q gradient matrix and its rank-r basis.
fn random_basis(d: usize, q: usize, r: usize, seed: u64) -> Subspace {
    let mut rng = Rng::new(seed);
    let g: Vec<f32> = (0..d * q).map(|_| rng.normal() as f32).collect();
    Subspace::from_matrix(&g, d, q, r, SubspaceMethod::Gram).unwrap()
}

/// J(theta) = -||theta - theta_opt||^2 (in f64).
fn quadratic(theta_opt: Vec<f32>) -> impl FnMut(&[f32]) -> Result<f64> {
    move |t: &[f32]| Ok(-t.iter().zip(&theta_opt).map(|(&a, &b)| (a as f64 - b as f64).powi(2)).sum::<f64>())
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}

/// theta_opt = theta_base + A z_opt + (a component outside the subspace).
fn problem(b: &Subspace, z_opt: &[f64], seed: u64) -> (Vec<f32>, Vec<f32>) {
    let d = b.dim();
    let mut rng = Rng::new(seed);
    let theta_base: Vec<f32> = (0..d).map(|_| rng.normal() as f32 * 0.1).collect();
    let mut opt = vec![0.0f32; d];
    b.apply(&theta_base, z_opt, &mut opt).unwrap();
    // Add an orthogonal offset: it lowers every return by the same constant.
    let mut off: Vec<f32> = (0..d).map(|_| rng.normal() as f32).collect();
    let c = b.project(&off).unwrap();
    for (j, cj) in c.iter().enumerate() {
        for (o, a) in off.iter_mut().zip(b.column(j)) {
            *o -= (*cj as f32) * a;
        }
    }
    for (o, f) in opt.iter_mut().zip(&off) {
        *o += 0.01 * f;
    }
    (theta_base, opt)
}

#[test]
fn tfms3_round_improves_on_the_center_of_a_quadratic() {
    let r = 15;
    let b = random_basis(2000, 32, r, 1);
    // The optimum at distance 0.02 from z = 0: beyond the first ball (radius 0.01), within
    // reach of the moving center.
    let mut z_opt = vec![0.0; r];
    z_opt[0] = 0.012;
    z_opt[3] = -0.016;
    let (theta_base, theta_opt) = problem(&b, &z_opt, 2);
    let params = SearchParams::default(); // K = T = 16, N = 256, sigma 0.005, r_local 0.01
    let mut gp = GpSurrogate::new();
    let o = run_round(&params, &b, &theta_base, Some(&mut gp), &mut Rng::new(3), &mut quadratic(theta_opt)).unwrap();
    assert_eq!(o.rollouts, 32);
    let (base, y0, best) = (o.base_return.unwrap(), o.y0.unwrap(), o.y_best.unwrap());
    assert!(y0 > base, "the initial context already improves on z = 0");
    assert!(best > y0, "guided rollouts improve on the initial context: {best} vs {y0}");
    // The winner is closer to the optimum than z = 0 is, by a clear margin.
    let d0 = dist(&[0.0; 15], &z_opt);
    let db = dist(&o.z_best, &z_opt);
    assert!(db < 0.7 * d0, "distance to optimum {db} vs {d0}");
    // Guided iterations walk: the best is a guided point, beyond the first ball.
    assert!(o.best_index.unwrap() >= 16);
    assert!(o.z_best_norm() > 0.01);
}

#[test]
fn gp_guided_search_beats_random_search_on_a_smooth_function() {
    // Average over seeds; each seed draws a new basis, base point and optimum direction.
    let r = 15;
    let mut gain_gp = 0.0;
    let mut gain_rand = 0.0;
    let mut wins = 0;
    let seeds = 6;
    for s in 0..seeds {
        let b = random_basis(500, 24, r, 100 + s);
        let mut rng = Rng::new(200 + s);
        let mut z_opt: Vec<f64> = (0..r).map(|_| rng.normal()).collect();
        let n = z_opt.iter().map(|v| v * v).sum::<f64>().sqrt();
        z_opt.iter_mut().for_each(|v| *v *= 0.03 / n);
        let (theta_base, theta_opt) = problem(&b, &z_opt, 300 + s);
        let mut gp = GpSurrogate::new();
        let p = SearchParams { variant: Variant::Tfms3, ..Default::default() };
        let og = run_round(&p, &b, &theta_base, Some(&mut gp), &mut Rng::new(s), &mut quadratic(theta_opt.clone())).unwrap();
        let p = SearchParams { variant: Variant::Random, ..Default::default() };
        let or = run_round(&p, &b, &theta_base, None, &mut Rng::new(s), &mut quadratic(theta_opt)).unwrap();
        assert_eq!((og.rollouts, or.rollouts), (32, 32));
        assert_eq!(og.base_return, or.base_return);
        let g = og.y_best.unwrap() - og.base_return.unwrap();
        let rr = or.y_best.unwrap() - or.base_return.unwrap();
        gain_gp += g;
        gain_rand += rr;
        if g > rr {
            wins += 1;
        }
    }
    assert!(gain_gp > 1.5 * gain_rand, "mean gain GP {} vs random {}", gain_gp / seeds as f64, gain_rand / seeds as f64);
    assert!(wins >= 5, "GP won {wins} of {seeds} seeds");
}

#[test]
fn every_variant_spends_exactly_its_budget() {
    let b = random_basis(100, 10, 4, 5);
    let theta = vec![0.0f32; 100];
    for (k, t) in [(16usize, 16usize), (5, 7), (1, 0), (1, 3), (3, 0)] {
        for v in [Variant::Tfms3, Variant::Oneshot, Variant::Random, Variant::Td3] {
            let p = SearchParams { variant: v, context_size: k, inner_iters: t, candidates: 20, ..Default::default() };
            let mut calls = 0usize;
            let mut gp = GpSurrogate::new();
            let o = run_round(&p, &b, &theta, Some(&mut gp), &mut Rng::new(1), &mut |th: &[f32]| {
                calls += 1;
                Ok(th.iter().map(|&x| x as f64).sum::<f64>())
            })
            .unwrap();
            let expect = if v == Variant::Td3 { 0 } else { k + t };
            assert_eq!(calls, expect, "variant {v:?} K={k} T={t}");
            assert_eq!(o.rollouts, expect);
            assert_eq!(o.context_y.len(), expect);
            let guided = match v {
                Variant::Tfms3 => t,
                Variant::Oneshot => usize::from(k + t > 1),
                _ => 0,
            };
            assert_eq!(o.iterations.len(), guided, "variant {v:?} K={k} T={t}");
            assert_eq!(o.initial, expect - guided);
        }
    }
}

#[test]
fn a_failing_rollout_aborts_the_round_with_its_error() {
    let b = random_basis(60, 8, 3, 6);
    let theta = vec![0.1f32; 60];
    let p = SearchParams { context_size: 4, inner_iters: 4, candidates: 16, ..Default::default() };
    // Fail in the initial context (call 3) and in the guided phase (call 6).
    for fail_at in [1usize, 3, 6, 8] {
        let mut calls = 0;
        let mut gp = GpSurrogate::new();
        let e = run_round(&p, &b, &theta, Some(&mut gp), &mut Rng::new(2), &mut |_: &[f32]| {
            calls += 1;
            if calls == fail_at {
                Err(Error::callback(format!("env step failed at call {calls}")))
            } else {
                Ok(calls as f64)
            }
        })
        .unwrap_err();
        assert_eq!(e.kind, CallbackFailed);
        assert!(e.message.contains(&format!("call {fail_at}")), "{}", e.message);
        assert_eq!(calls, fail_at, "no rollout after the failure");
    }
}

#[test]
fn a_non_finite_return_is_an_error() {
    let b = random_basis(60, 8, 3, 7);
    let theta = vec![0.0f32; 60];
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        for (variant, at) in [(Variant::Tfms3, 2usize), (Variant::Tfms3, 7), (Variant::Random, 5)] {
            let p = SearchParams { variant, context_size: 4, inner_iters: 4, candidates: 16, ..Default::default() };
            let mut calls = 0;
            let mut gp = GpSurrogate::new();
            let e = run_round(&p, &b, &theta, Some(&mut gp), &mut Rng::new(3), &mut |_: &[f32]| {
                calls += 1;
                Ok(if calls == at { bad } else { 1.0 + calls as f64 })
            })
            .unwrap_err();
            assert_eq!(e.kind, NonFinite, "{}", e.message);
            assert_eq!(calls, at);
        }
    }
}

#[test]
fn pipeline_from_gradient_history_finds_the_gradient_direction() {
    // Actor "gradients" of J(theta) = -||theta - theta_opt||^2 at noisy points around the
    // base: 2 (theta_opt - theta) + noise. Their top directions contain theta_opt - theta_base,
    // so the search moves toward theta_opt.
    let d = 3000;
    let mut rng = Rng::new(11);
    let theta_base: Vec<f32> = (0..d).map(|_| rng.normal() as f32 * 0.1).collect();
    let dir: Vec<f32> = (0..d).map(|_| rng.normal() as f32).collect();
    let n = dir.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt() as f32;
    let theta_opt: Vec<f32> = theta_base.iter().zip(&dir).map(|(t, g)| t + 0.03 * g / n).collect();
    let mut hist = GradientHistory::new(d, 64, 2).unwrap();
    for _ in 0..200 {
        let g: Vec<f32> = theta_opt
            .iter()
            .zip(&theta_base)
            .map(|(o, t)| 2.0 * (o - t) + 0.0005 * rng.normal() as f32)
            .collect();
        hist.push(&g).unwrap();
    }
    assert_eq!(hist.len(), 64);
    let b = Subspace::from_history(&hist, 15, SubspaceMethod::Gram).unwrap();
    assert_eq!(b.rank(), 15);
    // The optimum direction is (almost) the first basis vector.
    let delta: Vec<f32> = theta_opt.iter().zip(&theta_base).map(|(o, t)| o - t).collect();
    let c = b.project(&delta).unwrap();
    let cn = c.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!((cn - 0.03).abs() < 1e-3 && c[0].abs() > 0.99 * cn, "{c:?}");
    let mut gp = GpSurrogate::new();
    let o = run_round(&SearchParams::default(), &b, &theta_base, Some(&mut gp), &mut Rng::new(4), &mut quadratic(theta_opt))
        .unwrap();
    let (base, best) = (o.base_return.unwrap(), o.y_best.unwrap());
    assert!(best > base);
    // The best step goes along +delta (z_0 has the sign of c[0]).
    assert!(o.z_best[0] * c[0].signum() > 0.01, "{:?}", o.z_best);
}
