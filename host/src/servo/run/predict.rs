//! The features between frames: the latest measurement carried along by the joint motion
//! since its exposure [4.20].

use crate::control::{Feature, VisualModel};
use nalgebra::{Vector2, Vector6};

/// The features as a function of the joints, linearised about the latest measurement [4.20]:
/// s(q) = s(q_e) + J (q - q_e), with the system Jacobian J of §6 evaluated at the joints of the
/// tick that built it. Empty before the first measurement; when a feature of the measurement is
/// lost the prediction keeps the measurement as it is (nothing to extrapolate from).
#[derive(Debug, Clone, Default)]
pub struct Prediction {
    base: Vec<Feature>,
    q_e: Vector6<f64>,
    j: Option<nalgebra::DMatrix<f64>>,
}

impl Prediction {
    /// Linearises about the measurement `m` taken at `q_e`, with J evaluated at `q`.
    pub fn new(model: &VisualModel, m: &[Feature], q_e: &Vector6<f64>, q: &Vector6<f64>) -> Self {
        let j = (!m.iter().any(|f| f.lost) && m.len() == model.n_features()).then(|| {
            let px: Vec<Vector2<f64>> = m.iter().map(|f| f.px).collect();
            let l = model.image_jacobian(&px, &model.depth.depths());
            model.system_jacobian(&l, q)
        });
        Prediction {
            base: m.to_vec(),
            q_e: *q_e,
            j,
        }
    }

    /// The predicted features at joint position `q`.
    pub fn at(&self, q: &Vector6<f64>) -> Vec<Feature> {
        let Some(j) = &self.j else {
            return self.base.clone();
        };
        let ds = j * nalgebra::DVector::from_iterator(6, (q - self.q_e).iter().copied());
        self.base
            .iter()
            .enumerate()
            .map(|(k, f)| Feature {
                px: f.px + Vector2::new(ds[2 * k], ds[2 * k + 1]),
                lost: f.lost,
            })
            .collect()
    }

    /// [`Prediction::at`] as tracker search centres (none for a lost feature).
    pub fn hints_at(&self, q: &Vector6<f64>) -> Vec<Option<(f32, f32)>> {
        self.at(q)
            .iter()
            .map(|f| (!f.lost).then_some((f.px.x as f32, f.px.y as f32)))
            .collect()
    }

    /// True before the first measurement.
    pub fn is_empty(&self) -> bool {
        self.base.is_empty()
    }
}
