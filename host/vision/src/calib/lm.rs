//! A small Levenberg-Marquardt least-squares solver (forward-difference Jacobian), shared by
//! the DLT refinement and Zhang's calibration. Hand-written because the problems are tiny
//! (at most a few dozen parameters) and it must work on nalgebra 0.35 types directly.

use nalgebra::{DMatrix, DVector};

/// Minimises `||r(p)||^2` from `p0`; returns the best parameters found and their cost.
pub fn minimise(
    p0: DVector<f64>,
    residuals: impl Fn(&DVector<f64>) -> DVector<f64>,
    max_iterations: usize,
) -> (DVector<f64>, f64) {
    let mut p = p0;
    let mut r = residuals(&p);
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    let n = p.len();
    for _ in 0..max_iterations {
        // forward-difference Jacobian
        let mut j = DMatrix::zeros(r.len(), n);
        for k in 0..n {
            let h = 1e-7 * p[k].abs().max(1e-2);
            let mut q = p.clone();
            q[k] += h;
            let rq = residuals(&q);
            j.set_column(k, &((rq - &r) / h));
        }
        let jtj = j.transpose() * &j;
        let g = j.transpose() * &r;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for k in 0..n {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-9);
            }
            let Some(step) = a.lu().solve(&(-&g)) else {
                lambda *= 10.0;
                continue;
            };
            let q = &p + &step;
            let rq = residuals(&q);
            let cq = rq.norm_squared();
            if cq.is_finite() && cq < cost {
                let rel = (cost - cq) / cost.max(1e-300);
                p = q;
                r = rq;
                cost = cq;
                lambda = (lambda * 0.3).max(1e-12);
                improved = true;
                if rel < 1e-12 {
                    return (p, cost);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (p, cost)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_an_exponential() {
        // y = 2 exp(-0.5 x) + 1
        let xs: Vec<f64> = (0..20).map(|i| i as f64 * 0.3).collect();
        let res = |p: &DVector<f64>| {
            DVector::from_iterator(
                xs.len(),
                xs.iter()
                    .map(|&x| p[0] * (-p[1] * x).exp() + p[2] - (2.0 * (-0.5 * x).exp() + 1.0)),
            )
        };
        let (p, cost) = minimise(DVector::from_vec(vec![1.0, 1.0, 0.0]), res, 100);
        assert!(cost < 1e-16, "{cost}");
        assert!(
            (p[0] - 2.0).abs() < 1e-6 && (p[1] - 0.5).abs() < 1e-6 && (p[2] - 1.0).abs() < 1e-6
        );
    }
}
