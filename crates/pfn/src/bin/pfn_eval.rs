//! `pfn-eval`: how well the PFN, the GP, ridge and a random pick screen candidates.
//!
//! ```text
//! pfn-eval prior --model models/tfms3-pfn-v2.ckpt [--tasks 200] [--seed 1000] [--full-random CKPT]
//! pfn-eval pools --model models/tfms3-pfn-v2.ckpt runs/pools/*/search.jsonl [--context 32] [--splits 3]
//! ```
//!
//! `prior`: held-out tasks of the training prior (15 dimensions, 32 context rows, 256
//! candidates, as a paper round sees them; `--mixed` draws the full prior's sizes).
//! `pools`: the ground-truth pools the diagnostic logs (`diag_every`): every candidate of a
//! round rolled out; each pool is split into `--context` context rows and the rest as test
//! rows, `--splits` times, for the single-episode and (when logged) the multi-episode targets.
//! Prints markdown tables (mean ± standard error over tasks) and writes per-task CSV with `--csv`.

use clap::{Parser, Subcommand};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use tabpfn_v2::{MemberKinds, RegressorConfig, TabPfnModel};
use tfms3::rng::Rng;
use tfms3_pfn::eval::{mean_se, prior_tasks, score, EvalTask, GpMethod, Method, PfnMethod, RandomMethod, RidgeMethod, Scores};
use tfms3_pfn::prior::PriorConfig;

#[derive(Parser)]
#[command(name = "pfn-eval", version, about = "Screening quality of the PFN against the GP, ridge and a random pick")]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
    /// The PFN checkpoint (official TabPFN v2 format).
    #[arg(long, global = true, default_value = "models/tfms3-pfn-v2.ckpt")]
    model: PathBuf,
    /// Ensemble members of the PFN (tfms3's pfn_n_estimators default).
    #[arg(long, global = true, default_value_t = 1)]
    members: usize,
    /// Run the PFN with the official ensemble's member transforms (quantile + SVD and
    /// safepower) instead of tfms3's safepower members.
    #[arg(long, global = true)]
    official_members: bool,
    /// Also score this checkpoint (e.g. the full-size architecture with random weights,
    /// build/tabpfn-full/full.ckpt) with one member, as a sanity floor.
    #[arg(long, global = true)]
    full_random: Option<PathBuf>,
    /// Per-task scores as CSV.
    #[arg(long, global = true)]
    csv: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Held-out tasks of the training prior.
    Prior {
        #[arg(long, default_value_t = 200)]
        tasks: usize,
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// Draw dimensions and context sizes from the full prior instead of 15 x 32.
        #[arg(long)]
        mixed: bool,
    },
    /// Calibration: shape statistics of the prior's tasks next to those of real pools.
    Calibrate {
        logs: Vec<PathBuf>,
        #[arg(long, default_value_t = 300)]
        tasks: usize,
        #[arg(long, default_value_t = 2000)]
        seed: u64,
    },
    /// Real candidate pools from search.jsonl round logs (diag_every).
    Pools {
        logs: Vec<PathBuf>,
        #[arg(long, default_value_t = 32)]
        context: usize,
        #[arg(long, default_value_t = 3)]
        splits: usize,
    },
}

fn methods(a: &Args) -> Result<Vec<Box<dyn Method>>, String> {
    let model = Arc::new(TabPfnModel::load(&a.model).map_err(|e| e.to_string())?);
    let mut m: Vec<Box<dyn Method>> = vec![Box::new(PfnMethod {
        label: "pfn".into(),
        model,
        cfg: RegressorConfig {
            n_estimators: a.members,
            members: if a.official_members { MemberKinds::Official } else { MemberKinds::SafePower },
            ..Default::default()
        },
    })];
    m.push(Box::new(GpMethod(Default::default())));
    m.push(Box::new(RidgeMethod));
    m.push(Box::new(RandomMethod(Rng::new(77))));
    if let Some(p) = &a.full_random {
        let model = Arc::new(TabPfnModel::load(p).map_err(|e| e.to_string())?);
        m.push(Box::new(PfnMethod { label: "full-size random".into(), model, cfg: RegressorConfig { n_estimators: 1, ..Default::default() } }));
    }
    Ok(m)
}

/// A group of tasks (one row of a table) and its tasks.
type Groups = BTreeMap<String, Vec<EvalTask>>;

fn pools(logs: &[PathBuf], context: usize, splits: usize) -> Result<Groups, String> {
    let mut g = Groups::new();
    for path in logs {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let env = path.parent().and_then(|d| std::fs::read_to_string(d.join("config.json")).ok())
            .and_then(|c| serde_json::from_str::<serde_json::Value>(&c).ok())
            .and_then(|v| v["env"].as_str().map(str::to_owned))
            .unwrap_or_else(|| path.display().to_string());
        for (ln, line) in text.lines().enumerate() {
            let v: serde_json::Value = serde_json::from_str(line).map_err(|e| format!("{}:{}: {e}", path.display(), ln + 1))?;
            let d = &v["diagnostic"];
            if d.is_null() {
                continue;
            }
            let nums = |k: &str| -> Option<Vec<f64>> { d[k].as_array().map(|a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect()) };
            let cand = nums("candidates").ok_or("diagnostic without candidates")?;
            let rank = v["rank"].as_u64().ok_or("round without rank")? as usize;
            let n = cand.len() / rank;
            let step = v["env_step"].as_u64().unwrap_or(0);
            let means = nums("true_mean");
            for (target, y) in [("1 episode", nums("true_single")), (&format!("{}-episode mean", d["episodes"]), means.clone())] {
                let Some(y) = y else { continue };
                // The single-episode target's cleaner reference: the multi-episode mean.
                let alt = if target == "1 episode" { means.clone().filter(|m| m.len() == y.len()) } else { None };
                if y.len() != n || n <= context + 1 {
                    continue;
                }
                for s in 0..splits {
                    let mut idx: Vec<usize> = (0..n).collect();
                    let mut rng = Rng::stream(step ^ 0x706f_6f6c, s as u64);
                    for i in (1..n).rev() {
                        idx.swap(i, rng.below(i as u64 + 1) as usize);
                    }
                    let rows = |ix: &[usize]| -> Vec<f64> { ix.iter().flat_map(|&i| cand[i * rank..(i + 1) * rank].to_vec()).collect() };
                    let t = EvalTask {
                        dim: rank,
                        x_ctx: rows(&idx[..context]),
                        y_ctx: idx[..context].iter().map(|&i| y[i]).collect(),
                        x_test: rows(&idx[context..]),
                        y_test: idx[context..].iter().map(|&i| y[i]).collect(),
                        y_test_alt: alt.as_ref().map(|m| idx[context..].iter().map(|&i| m[i]).collect()),
                    };
                    g.entry(format!("{env} @ {}k, {target}", step / 1000)).or_default().push(t);
                }
            }
        }
    }
    if g.is_empty() {
        return Err("no diagnostic pools in the logs (run with diag_every > 0)".into());
    }
    Ok(g)
}

fn fmt(v: &[f64], digits: usize) -> String {
    let (m, se) = mean_se(v);
    if m.is_nan() {
        "-".into()
    } else {
        format!("{m:.digits$} ± {se:.digits$}")
    }
}

/// Shape statistics of one set of returns (all rows of a task or a pool): skewness and excess
/// kurtosis of the returns, the share of rows more than 5 robust standard deviations
/// (1.4826 MAD) below the median, and how far the returns follow a cleaner version of
/// themselves (`reference`: the latent for prior tasks, the multi-episode mean for pools).
fn shape(y: &[f64], reference: Option<&[f64]>) -> [f64; 4] {
    let n = y.len() as f64;
    let m = y.iter().sum::<f64>() / n;
    let s = (y.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n).sqrt().max(1e-300);
    let skew = y.iter().map(|v| ((v - m) / s).powi(3)).sum::<f64>() / n;
    let kurt = y.iter().map(|v| ((v - m) / s).powi(4)).sum::<f64>() / n - 3.0;
    let mut sorted = y.to_vec();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let med = sorted[sorted.len() / 2];
    let mut dev: Vec<f64> = y.iter().map(|v| (v - med).abs()).collect();
    dev.sort_by(|a, b| a.total_cmp(b));
    let rsd = 1.4826 * dev[dev.len() / 2];
    let low = y.iter().filter(|&&v| v < med - 5.0 * rsd).count() as f64 / n;
    let rel = reference.map_or(f64::NAN, |r| tfms3_pfn::eval::spearman(y, r));
    [skew, kurt, low, rel]
}

fn calibrate(logs: &[PathBuf], tasks: usize, seed: u64) -> Result<String, String> {
    let mut rows: Vec<(String, Vec<[f64; 4]>, Vec<f64>)> = Vec::new();
    let prior = PriorConfig { dims: (15, 15), context: (32, 32), ..Default::default() };
    let mut st = Vec::new();
    let mut ridge = Vec::new();
    for t in prior_tasks(&prior, tasks, seed) {
        let y: Vec<f64> = t.y_ctx.iter().chain(&t.y_test).copied().collect();
        let f: Vec<f64> = t.y_ctx.iter().map(|_| f64::NAN).chain(t.y_test_alt.clone().unwrap()).collect();
        // the latent is only kept for the test rows: compare on those
        let n = t.y_ctx.len();
        st.push(shape(&y, None));
        let last = st.last_mut().unwrap();
        last[3] = tfms3_pfn::eval::spearman(&y[n..], &f[n..]);
        ridge.push(score(&mut RidgeMethod, &t)?.spearman);
    }
    rows.push(("prior (15 dims, 32 + 256 rows)".into(), st, ridge));
    let groups = pools(logs, 32, 3)?;
    for (name, tasks) in &groups {
        let mut st = Vec::new();
        let mut ridge = Vec::new();
        for (i, t) in tasks.iter().enumerate() {
            if i % 3 == 0 {
                // one shape row per pool (the splits share the returns)
                let y: Vec<f64> = t.y_ctx.iter().chain(&t.y_test).copied().collect();
                st.push(shape(&y, None));
                if let Some(alt) = &t.y_test_alt {
                    st.last_mut().unwrap()[3] = tfms3_pfn::eval::spearman(&t.y_test, alt);
                }
            }
            ridge.push(score(&mut RidgeMethod, t)?.spearman);
        }
        rows.push((name.clone(), st, ridge));
    }
    let med = |v: Vec<f64>| -> f64 {
        let mut v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return f64::NAN;
        }
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let mut s = String::from(
        "| tasks | n | skewness (median) | excess kurtosis (median) | share > 5 robust sd below the median (mean) | Spearman(y, latent or multi-episode mean) (median) | ridge Spearman, 32 context rows (mean) |\n|---|---|---|---|---|---|---|\n",
    );
    for (name, st, ridge) in rows {
        let col = |k: usize| st.iter().map(|r| r[k]).collect::<Vec<f64>>();
        let low = col(2);
        s += &format!(
            "| {name} | {} | {:.2} | {:.1} | {:.3} | {:.2} | {:.3} |\n",
            st.len(),
            med(col(0)),
            med(col(1)),
            low.iter().sum::<f64>() / low.len().max(1) as f64,
            med(col(3)),
            mean_se(&ridge).0
        );
    }
    Ok(s)
}

fn main() {
    let a = Args::parse();
    if let Cmd::Calibrate { logs, tasks, seed } = &a.cmd {
        match calibrate(logs, *tasks, *seed) {
            Ok(s) => println!("{s}"),
            Err(e) => {
                eprintln!("pfn-eval: {e}");
                std::process::exit(1)
            }
        }
        return;
    }
    let groups = match &a.cmd {
        Cmd::Prior { tasks, seed, mixed } => {
            let prior = if *mixed { PriorConfig::default() } else { PriorConfig { dims: (15, 15), context: (32, 32), ..Default::default() } };
            let label = if *mixed { "prior, full sizes (1-32 dims, 8-64 rows)" } else { "prior, 15 dims, 32 context rows" };
            Ok(Groups::from([(label.to_string(), prior_tasks(&prior, *tasks, *seed))]))
        }
        Cmd::Pools { logs, context, splits } => pools(logs, *context, *splits),
        Cmd::Calibrate { .. } => unreachable!("handled above"),
    };
    let groups = groups.unwrap_or_else(|e| {
        eprintln!("pfn-eval: {e}");
        std::process::exit(1)
    });
    let mut ms = methods(&a).unwrap_or_else(|e| {
        eprintln!("pfn-eval: {e}");
        std::process::exit(1)
    });
    let mut csv = String::from("group,task,method,spearman,top1_percentile,nll,spearman_latent,top1_latent,seconds\n");
    let mut table = String::new();
    let prior_mode = matches!(a.cmd, Cmd::Prior { .. });
    table += if prior_mode {
        "| tasks | method | Spearman (y) | top-1 pct (y) | Spearman (latent) | top-1 pct (latent) | NLL / std(y_ctx) | ms per fit+predict |\n|---|---|---|---|---|---|---|---|\n"
    } else {
        "| pools | method | Spearman | top-1 percentile | NLL / std(y_ctx) | ms per fit+predict |\n|---|---|---|---|---|---|\n"
    };
    let mut overall: BTreeMap<String, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for (gname, tasks) in &groups {
        for m in ms.iter_mut() {
            let mut all: Vec<Scores> = Vec::new();
            for (i, t) in tasks.iter().enumerate() {
                match score(m.as_mut(), t) {
                    Ok(s) => {
                        let o = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v:.5}"));
                        csv += &format!("\"{gname}\",{i},{},{:.5},{:.3},{},{},{},{:.5}\n", m.name(), s.spearman, s.top1, o(s.nll), o(s.spearman_alt), o(s.top1_alt), s.seconds);
                        all.push(s);
                    }
                    Err(e) => eprintln!("pfn-eval: {gname} task {i} {}: {e}", m.name()),
                }
            }
            let col = |f: &dyn Fn(&Scores) -> Option<f64>| -> Vec<f64> { all.iter().filter_map(f).collect() };
            let sp = col(&|s| Some(s.spearman));
            let t1 = col(&|s| Some(s.top1));
            let nll = col(&|s| s.nll);
            let ms_ = col(&|s| Some(s.seconds * 1e3));
            let e = overall.entry(m.name()).or_default();
            e.0.push(mean_se(&sp).0);
            e.1.push(mean_se(&t1).0);
            if prior_mode {
                table += &format!(
                    "| {gname} ({}) | {} | {} | {} | {} | {} | {} | {:.1} |\n",
                    tasks.len(), m.name(), fmt(&sp, 3), fmt(&t1, 1),
                    fmt(&col(&|s| s.spearman_alt), 3), fmt(&col(&|s| s.top1_alt), 1), fmt(&nll, 3), mean_se(&ms_).0
                );
            } else {
                table += &format!("| {gname} ({}) | {} | {} | {} | {} | {:.1} |\n", tasks.len(), m.name(), fmt(&sp, 3), fmt(&t1, 1), fmt(&nll, 3), mean_se(&ms_).0);
            }
            eprintln!("pfn-eval: {gname}: {} done", m.name());
        }
    }
    if !prior_mode {
        table += "\nAveraged over the pool groups above (each group weighs the same):\n\n| method | mean Spearman | mean top-1 percentile |\n|---|---|---|\n";
        for (name, (sp, t1)) in &overall {
            table += &format!("| {name} | {:.3} | {:.1} |\n", mean_se(sp).0, mean_se(t1).0);
        }
    }
    println!("{table}");
    if let Some(p) = &a.csv {
        if let Err(e) = std::fs::write(p, csv) {
            eprintln!("pfn-eval: {}: {e}", p.display());
            std::process::exit(1);
        }
    }
}
