//! The paper's tuning procedure, step by step, and the robust refinement after it.

use std::time::Instant;

use serde::Serialize;
use trident_control::controller::CtGains;
use trident_control::npd::NpdAxis;
use trident_control::{ControllerGains, PlantConfig};

use super::evaluate::{Evaluator, Score, corners};
use super::optimizer::NelderMead;

/// Ringing share of the error above which the loop "oscillates slightly" (step 1).
pub const SLIGHT_OSCILLATION: f64 = 0.7;
/// Ringing share below which it counts as damped (steps 2–7 keep below it).
pub const DAMPED: f64 = 0.5;
/// Peak torques stay below this share of the robot's limit.
pub const TORQUE_MARGIN: f64 = 0.95;

/// Which law and how far to go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TuneOptions {
    /// NCT (all seven steps) or CT (steps 1–3: CT is NCT with a1 = a2 = 1).
    pub nct: bool,
    /// Refine with Nelder–Mead after the procedure (on by default).
    pub optimize: bool,
    /// Objective evaluations the optimizer may spend (each is 1 + 4 runs).
    pub max_evaluations: usize,
}

impl Default for TuneOptions {
    fn default() -> Self {
        Self {
            nct: true,
            // The procedure alone does not beat the paper's parameters 1; with the robust
            // optimizer it does (server/tests/tuning.rs).
            optimize: true,
            max_evaluations: 60,
        }
    }
}

/// One step's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct StepReport {
    /// `1`, `2`, …, `optimizer`.
    pub step: String,
    /// What it did and found.
    pub detail: String,
    /// The gains after it.
    pub gains: ControllerGains,
    /// RMS error per axis with them [m].
    pub rms_error_m: [f64; 2],
    /// Peak torque per actuator [N·m].
    pub peak_torque_nm: [f64; 3],
    /// Ringing share of the error.
    pub oscillation: f64,
    /// Simulated runs this step used.
    pub runs: usize,
}

impl StepReport {
    /// Largest peak torque [N·m].
    pub fn peak_torque_max_nm(&self) -> f64 {
        self.peak_torque_nm.iter().fold(0.0, |a, b| a.max(*b))
    }
}

/// How far a tuning is, as it goes: each step as it finishes, and inside the optimizer each
/// evaluation (a point of the simplex on the nominal and the perturbed plants).
#[derive(Debug, Clone, Copy)]
pub enum TuneProgress<'a> {
    /// A step finished.
    Step(&'a StepReport),
    /// The optimizer has evaluated `done` points of at most `budget`
    /// ([`TuneOptions::max_evaluations`]; it may stop sooner, when the simplex has converged,
    /// or pass it by the few points of its last move).
    Evaluation {
        /// Points evaluated so far.
        done: usize,
        /// The most it evaluates.
        budget: usize,
        /// Since the optimizer started [s].
        elapsed_s: f64,
    },
}

impl TuneProgress<'_> {
    /// For an evaluation: the optimizer's time left at its rate so far, if it spends its whole
    /// budget [s].
    pub fn eta_s(&self) -> Option<f64> {
        match *self {
            TuneProgress::Evaluation {
                done,
                budget,
                elapsed_s,
            } if done > 0 => Some(elapsed_s / done as f64 * budget.saturating_sub(done) as f64),
            _ => None,
        }
    }
}

/// Everything the tuning found.
#[derive(Debug, Clone)]
pub struct TuneResult {
    /// Each step.
    pub steps: Vec<StepReport>,
    /// The final gains' run on the nominal plant.
    pub tuned: Score,
    /// The paper's gains on the same plant and path (NCT parameters 1, or the paper's CT).
    pub baseline: Score,
    /// The final gains on the plants perturbed by ±20 % in inertia and friction.
    pub robustness: Vec<(String, Score)>,
    /// Simulated runs in all.
    pub runs: usize,
    /// Wall time [s].
    pub seconds: f64,
}

/// NCT with shared kp, kd, a1, a2 and per-axis d1, d2 (kp and kd may differ per axis too).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Nct {
    kp: [f64; 2],
    kd: [f64; 2],
    d1: [f64; 2],
    d2: [f64; 2],
    a1: f64,
    a2: f64,
}

impl Nct {
    fn linear(kp: f64, kd: f64) -> Self {
        Self {
            kp: [kp; 2],
            kd: [kd; 2],
            d1: [1e-4; 2],
            d2: [1e-3; 2],
            a1: 1.0,
            a2: 1.0,
        }
    }

    fn gains(&self, nct: bool) -> ControllerGains {
        if nct {
            ControllerGains::Nct([0, 1].map(|i| NpdAxis {
                kp: self.kp[i],
                kd: self.kd[i],
                d1: self.d1[i],
                d2: self.d2[i],
                a1: self.a1.clamp(0.5, 1.0),
                a2: self.a2.clamp(1.0, 1.5),
            }))
        } else {
            ControllerGains::Ct(CtGains {
                klp: self.kp,
                kld: self.kd,
            })
        }
    }
}

struct Tuner<'a> {
    evaluator: &'a Evaluator,
    plant: &'a PlantConfig,
    nct: bool,
    steps: Vec<StepReport>,
    runs_at_step_start: usize,
    on_progress: &'a mut dyn FnMut(TuneProgress<'_>),
}

impl Tuner<'_> {
    fn scores(&self, candidates: &[Nct]) -> Vec<Score> {
        let jobs: Vec<(ControllerGains, &PlantConfig)> = candidates
            .iter()
            .map(|c| (c.gains(self.nct), self.plant))
            .collect();
        self.evaluator.score_all(&jobs)
    }

    fn acceptable(&self, s: &Score) -> bool {
        s.stable
            && s.oscillation < DAMPED
            && s.peak_torque_max_nm() < TORQUE_MARGIN * self.evaluator.torque_limit_nm()
    }

    /// The candidate with the lowest RMS among the acceptable ones, if any.
    fn best(&self, candidates: &[Nct], scores: &[Score]) -> Option<(Nct, Score)> {
        candidates
            .iter()
            .zip(scores)
            .filter(|(_, s)| self.acceptable(s))
            .min_by(|a, b| a.1.rms_norm_m().total_cmp(&b.1.rms_norm_m()))
            .map(|(c, s)| (*c, s.clone()))
    }

    /// Steps 6 and 7: try each exponent with its gain rescaled by `set` (which keeps the
    /// small-error gain of `base`, times 1, 1.15 or 1.3); the best acceptable, or `current`.
    fn exponent_step(
        &self,
        current: Nct,
        score: Score,
        exponents: &[f64],
        set: impl Fn(&mut Nct, f64, f64, &Nct),
    ) -> (Nct, Score) {
        let mut cands = vec![current];
        for &exponent in exponents {
            for scale in [1.0, 1.15, 1.3] {
                let mut c = current;
                set(&mut c, exponent, scale, &current);
                cands.push(c);
            }
        }
        let scores = self.scores(&cands);
        self.best(&cands, &scores).unwrap_or((current, score))
    }

    fn record(&mut self, step: &str, detail: String, score: &Score) {
        let runs = self.evaluator.runs();
        self.steps.push(StepReport {
            step: step.into(),
            detail,
            gains: score.gains,
            rms_error_m: score.rms_error_m,
            peak_torque_nm: score.peak_torque_nm,
            oscillation: score.oscillation,
            runs: runs - self.runs_at_step_start,
        });
        self.runs_at_step_start = runs;
        if let Some(last) = self.steps.last() {
            (self.on_progress)(TuneProgress::Step(last));
        }
    }
}

fn grid(start: f64, ratio: f64, n: usize) -> Vec<f64> {
    (0..n).map(|k| start * ratio.powi(k as i32)).collect()
}

/// Tune for `evaluator`'s trajectory on `plant`.
pub fn tune(evaluator: &Evaluator, plant: &PlantConfig, options: &TuneOptions) -> TuneResult {
    tune_with_progress(evaluator, plant, options, &mut |_| {})
}

/// [`tune`], calling `on_step` with each step's report as the step finishes.
pub fn tune_with_progress(
    evaluator: &Evaluator,
    plant: &PlantConfig,
    options: &TuneOptions,
    on_step: &mut dyn FnMut(&StepReport),
) -> TuneResult {
    tune_reporting(evaluator, plant, options, &mut |p| {
        if let TuneProgress::Step(s) = p {
            on_step(s);
        }
    })
}

/// [`tune`], calling `on_progress` as each step finishes and after each of the optimizer's
/// evaluations (on the calling thread, between batches of runs).
pub fn tune_reporting(
    evaluator: &Evaluator,
    plant: &PlantConfig,
    options: &TuneOptions,
    on_progress: &mut dyn FnMut(TuneProgress<'_>),
) -> TuneResult {
    let started = Instant::now();
    let mut t = Tuner {
        evaluator,
        plant,
        nct: options.nct,
        steps: Vec::new(),
        runs_at_step_start: evaluator.runs(),
        on_progress,
    };

    // Step 1: a1 = a2 = 1 (the linear law), light damping; raise kp until it rings slightly.
    let kd0 = 30.0;
    let kps = grid(2000.0, 1.4, 14);
    let cands: Vec<Nct> = kps.iter().map(|&kp| Nct::linear(kp, kd0)).collect();
    let scores = t.scores(&cands);
    let first_ringing = scores
        .iter()
        .position(|s| !s.stable || s.oscillation > SLIGHT_OSCILLATION)
        .unwrap_or(kps.len() - 1);
    let k1 = first_ringing.max(1);
    let kp1 = kps[k1];
    let s1 = scores[k1].clone();
    t.record(
        "1",
        format!(
            "raised kp with kd = {kd0}: slight oscillation from kp = {kp1:.0} (ringing share {:.2})",
            s1.oscillation
        ),
        &s1,
    );

    // Step 2: raise kd at that kp until the ringing is damped; the best damped one.
    let kds = grid(kd0 * 1.25, 1.25, 14);
    let cands: Vec<Nct> = kds.iter().map(|&kd| Nct::linear(kp1, kd)).collect();
    let scores = t.scores(&cands);
    let (mut current, mut score) = t
        .best(&cands, &scores)
        .unwrap_or_else(|| (cands[cands.len() - 1], scores[scores.len() - 1].clone()));
    t.record(
        "2",
        format!(
            "raised kd at kp = {kp1:.0}: damped, lowest RMS at kd = {:.1}",
            current.kd[0]
        ),
        &score,
    );

    // Step 3: trade kp against kd at a constant damping ratio (kp ∝ r², kd ∝ r), and each alone.
    let mut cands = Vec::new();
    for r in [0.8, 0.9, 1.1, 1.25, 1.4, 1.6, 1.8, 2.0, 2.25, 2.5] {
        cands.push(Nct::linear(current.kp[0] * r * r, current.kd[0] * r));
    }
    for r in [0.8, 1.25] {
        cands.push(Nct::linear(current.kp[0] * r, current.kd[0]));
        cands.push(Nct::linear(current.kp[0], current.kd[0] * r));
    }
    let scores = t.scores(&cands);
    if let Some((c, s)) = t.best(&cands, &scores)
        && s.rms_norm_m() < score.rms_norm_m()
    {
        current = c;
        score = s;
    }
    t.record(
        "3",
        format!(
            "traded kp and kd: kp = {:.0}, kd = {:.1}",
            current.kp[0], current.kd[0]
        ),
        &score,
    );

    if options.nct {
        // Steps 4–5: the linear zones from the errors of the linear law.
        current.d1 = score.max_error_m.map(|e| (0.5 * e).max(1e-6));
        current.d2 = score.max_error_rate_m_s.map(|e| (0.5 * e).max(1e-5));
        let s45 = t.scores(&[current]).remove(0);
        t.record(
            "4-5",
            format!(
                "d1 = half the largest error ({:.2e}, {:.2e} m), d2 = half the largest error rate ({:.2e}, {:.2e} m/s)",
                current.d1[0], current.d1[1], current.d2[0], current.d2[1]
            ),
            &s45,
        );

        // Step 6: lower a1 with kp: keep (or raise a little) the small-error stiffness kp·d1^(a1−1).
        (current, score) = t.exponent_step(
            current,
            score,
            &[0.9, 0.8, 0.7, 0.6, 0.5],
            |c, a1, s, base| {
                c.a1 = a1;
                c.kp = [0, 1].map(|i| s * base.kp[i] * base.d1[i].powf(1.0 - a1));
            },
        );
        t.record(
            "6",
            format!(
                "lowered a1 with kp: a1 = {:.2}, kp = {:.0} / {:.0}",
                current.a1, current.kp[0], current.kp[1]
            ),
            &score,
        );

        // Step 7: raise a2 with kd: keep (or raise a little) the small-rate damping kd·d2^(a2−1).
        (current, score) = t.exponent_step(
            current,
            score,
            &[1.1, 1.2, 1.3, 1.4, 1.5],
            |c, a2, s, base| {
                c.a2 = a2;
                c.kd = [0, 1].map(|i| s * base.kd[i] * base.d2[i].powf(1.0 - a2));
            },
        );
        t.record(
            "7",
            format!(
                "raised a2 with kd: a2 = {:.2}, kd = {:.1} / {:.1}",
                current.a2, current.kd[0], current.kd[1]
            ),
            &score,
        );
    }

    let robot = &evaluator.robot;
    let perturbed = corners(plant, 0.2, robot);
    if options.optimize {
        // Nelder–Mead over log scales of kp, kd, d1, d2 and a1, a2 themselves: the nominal RMS
        // plus a quarter of the perturbed plants' mean RMS, with every plant required stable,
        // damped and within the torque limit.
        let base = current;
        let dims = if options.nct { 6 } else { 2 };
        let candidate = |x: &[f64]| -> Nct {
            let mut c = base;
            c.kp = base.kp.map(|k| k * x[0].exp());
            c.kd = base.kd.map(|k| k * x[1].exp());
            if dims == 6 {
                c.d1 = base.d1.map(|d| d * x[2].exp());
                c.d2 = base.d2.map(|d| d * x[3].exp());
                c.a1 = (base.a1 + x[4]).clamp(0.5, 1.0);
                c.a2 = (base.a2 + x[5]).clamp(1.0, 1.5);
            }
            c
        };
        let limit = TORQUE_MARGIN * evaluator.torque_limit_nm();
        let nct = options.nct;
        let optimizer_started = Instant::now();
        let mut evaluated = 0;
        let on_progress = &mut t.on_progress;
        let objective = |xs: &[Vec<f64>]| -> Vec<f64> {
            let cands: Vec<Nct> = xs.iter().map(|x| candidate(x)).collect();
            let mut jobs: Vec<(ControllerGains, &PlantConfig)> = Vec::new();
            for c in &cands {
                jobs.push((c.gains(nct), plant));
                for p in &perturbed {
                    jobs.push((c.gains(nct), p));
                }
            }
            let scores = evaluator.score_all(&jobs);
            evaluated += xs.len();
            on_progress(TuneProgress::Evaluation {
                done: evaluated,
                budget: options.max_evaluations,
                elapsed_s: optimizer_started.elapsed().as_secs_f64(),
            });
            scores
                .chunks(1 + perturbed.len())
                .map(|group| {
                    let mut value = group[0].rms_norm_m()
                        + 0.25 * group[1..].iter().map(Score::rms_norm_m).sum::<f64>()
                            / perturbed.len() as f64;
                    for s in group {
                        if !s.stable || !value.is_finite() {
                            return 1.0;
                        }
                        value += 1e-3 * (s.oscillation - DAMPED).max(0.0);
                        value += 1e-5 * (s.peak_torque_max_nm() - limit).max(0.0);
                    }
                    value
                })
                .collect()
        };
        let minimum = NelderMead {
            initial_step: 0.15,
            max_evaluations: options.max_evaluations,
            tolerance: 1e-8,
        }
        .minimize(&vec![0.0; dims], objective);
        let refined = candidate(&minimum.x);
        let s = t.scores(&[refined]).remove(0);
        if t.acceptable(&s) && s.rms_norm_m() <= score.rms_norm_m() {
            current = refined;
            score = s;
        }
        t.record(
            "optimizer",
            format!(
                "Nelder–Mead, {} evaluations × {} plants: RMS {:.4} / {:.4} mm",
                minimum.evaluations,
                1 + perturbed.len(),
                score.rms_error_m[0] * 1e3,
                score.rms_error_m[1] * 1e3
            ),
            &score,
        );
    }
    let final_gains = current.gains(options.nct);
    let baseline_gains = if options.nct {
        ControllerGains::NCT_PAPER_1
    } else {
        ControllerGains::CT_PAPER
    };
    let mut jobs: Vec<(ControllerGains, &PlantConfig)> = vec![(baseline_gains, plant)];
    for p in &perturbed {
        jobs.push((final_gains, p));
    }
    let mut scores = evaluator.score_all(&jobs);
    let robust = scores.split_off(1);
    TuneResult {
        steps: t.steps,
        tuned: score,
        baseline: scores.remove(0),
        robustness: perturbed
            .iter()
            .map(|p| p.name.clone())
            .zip(robust)
            .collect(),
        runs: evaluator.runs(),
        seconds: started.elapsed().as_secs_f64(),
    }
}
