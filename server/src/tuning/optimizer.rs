//! Nelder–Mead, the derivative-free simplex method: the objective here is a closed-loop
//! simulation (noisy in its constraints, no gradient), over a handful of parameters.

/// Settings of one minimization.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NelderMead {
    /// Initial simplex: each vertex moves one coordinate by this much.
    pub initial_step: f64,
    /// Stop after this many objective evaluations.
    pub max_evaluations: usize,
    /// Stop when the simplex's values differ by less than this.
    pub tolerance: f64,
}

impl Default for NelderMead {
    fn default() -> Self {
        Self {
            initial_step: 0.2,
            max_evaluations: 120,
            tolerance: 1e-4,
        }
    }
}

/// The best point, its value, and the evaluations spent.
#[derive(Debug, Clone, PartialEq)]
pub struct Minimum {
    /// The point.
    pub x: Vec<f64>,
    /// Its objective value.
    pub value: f64,
    /// Objective evaluations.
    pub evaluations: usize,
}

impl NelderMead {
    /// Minimize `f` from `start`. `f_batch` evaluates several points at once (so they may run
    /// in parallel); the initial simplex and each shrink are one batch.
    pub fn minimize(
        &self,
        start: &[f64],
        mut f_batch: impl FnMut(&[Vec<f64>]) -> Vec<f64>,
    ) -> Minimum {
        let n = start.len();
        let mut simplex: Vec<Vec<f64>> = vec![start.to_vec()];
        for i in 0..n {
            let mut v = start.to_vec();
            v[i] += self.initial_step;
            simplex.push(v);
        }
        let mut values = f_batch(&simplex);
        let mut evaluations = simplex.len();
        while evaluations < self.max_evaluations {
            let mut order: Vec<usize> = (0..=n).collect();
            order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
            simplex = order.iter().map(|&i| simplex[i].clone()).collect();
            values = order.iter().map(|&i| values[i]).collect();
            if (values[n] - values[0]).abs() < self.tolerance {
                break;
            }
            let centroid: Vec<f64> = (0..n)
                .map(|j| simplex[..n].iter().map(|v| v[j]).sum::<f64>() / n as f64)
                .collect();
            let along = |t: f64| -> Vec<f64> {
                (0..n)
                    .map(|j| centroid[j] + t * (simplex[n][j] - centroid[j]))
                    .collect()
            };
            let reflected = along(-1.0);
            let fr = one(&mut f_batch, &reflected, &mut evaluations);
            if fr < values[0] {
                let expanded = along(-2.0);
                let fe = one(&mut f_batch, &expanded, &mut evaluations);
                if fe < fr {
                    simplex[n] = expanded;
                    values[n] = fe;
                } else {
                    simplex[n] = reflected;
                    values[n] = fr;
                }
            } else if fr < values[n - 1] {
                simplex[n] = reflected;
                values[n] = fr;
            } else {
                let contracted = if fr < values[n] {
                    along(-0.5)
                } else {
                    along(0.5)
                };
                let fc = one(&mut f_batch, &contracted, &mut evaluations);
                if fc < values[n].min(fr) {
                    simplex[n] = contracted;
                    values[n] = fc;
                } else {
                    // Shrink toward the best vertex.
                    let best = simplex[0].clone();
                    let shrunk: Vec<Vec<f64>> = simplex[1..]
                        .iter()
                        .map(|v| (0..n).map(|j| best[j] + 0.5 * (v[j] - best[j])).collect())
                        .collect();
                    let shrunk_values = f_batch(&shrunk);
                    evaluations += shrunk.len();
                    for (k, (v, fv)) in shrunk.into_iter().zip(shrunk_values).enumerate() {
                        simplex[k + 1] = v;
                        values[k + 1] = fv;
                    }
                }
            }
        }
        let best = (0..=n)
            .min_by(|&a, &b| values[a].total_cmp(&values[b]))
            .expect("a vertex");
        Minimum {
            x: simplex[best].clone(),
            value: values[best],
            evaluations,
        }
    }
}

fn one(
    f_batch: &mut impl FnMut(&[Vec<f64>]) -> Vec<f64>,
    x: &[f64],
    evaluations: &mut usize,
) -> f64 {
    *evaluations += 1;
    f_batch(&[x.to_vec()])[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_finds_the_minimum_of_rosenbrock_and_of_a_shifted_bowl() {
        let rosenbrock = |x: &[f64]| (1.0 - x[0]).powi(2) + 100.0 * (x[1] - x[0] * x[0]).powi(2);
        let m = NelderMead {
            initial_step: 0.5,
            max_evaluations: 2000,
            tolerance: 1e-12,
        }
        .minimize(&[-1.2, 1.0], |xs| {
            xs.iter().map(|x| rosenbrock(x)).collect()
        });
        assert!(
            (m.x[0] - 1.0).abs() < 1e-3 && (m.x[1] - 1.0).abs() < 1e-3,
            "{m:?}"
        );
        let bowl = |x: &[f64]| (0..4).map(|i| (x[i] - i as f64).powi(2)).sum::<f64>();
        let m = NelderMead {
            max_evaluations: 3000,
            tolerance: 1e-14,
            ..NelderMead::default()
        }
        .minimize(&[0.0; 4], |xs| xs.iter().map(|x| bowl(x)).collect());
        for i in 0..4 {
            assert!((m.x[i] - i as f64).abs() < 1e-3, "{m:?}");
        }
        assert!(m.evaluations <= 3000);
    }
}
