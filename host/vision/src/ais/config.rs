//! The tracker's settings: the representation, the reference's cell and clone counts, the
//! mutation, the thresholds, and the checks a configuration must pass.

use super::*;

/// AisTracker parameters. [`AisTrackerConfig::new`] gives the defaults for a representation.
#[derive(Debug, Clone, PartialEq)]
pub struct AisTrackerConfig {
    /// Cell representation.
    pub representation: Representation,
    /// Window side in pixels (template and histogram).
    pub size: usize,
    /// Clones L per frame.
    pub clones: usize,
    /// Memory cells N per B-cell (>= 1; cell 1 is fixed).
    pub cells: usize,
    /// Half-side of the square ROI in which clones are sampled, pixels.
    pub search_radius: usize,
    /// Somatic mutation rate [3.28].
    pub mutation: Mutation,
    /// Threshold e of the weight update [3.30].
    pub weight_threshold: f32,
    /// Length scale in pixels of the dynamics factor [3.27]; `None` turns it off,
    /// `Some(1.0)` is the reference's literal `exp(-||s - s_hat||)`.
    pub dynamics: Option<f32>,
    /// Appearance affinity below which a feature is reported lost.
    pub lost_threshold: f32,
    /// Local hill-climb plus parabolic sub-pixel refinement of the winning clone.
    pub refine: bool,
    /// Circle radius of the contour representation, pixels (the reference: 20).
    pub contour_radius: f32,
    /// Template only: re-align each result with cell 1 under rotation + translation to stop
    /// drift ([`crate::align`]); kept only if NCC >= 0.85 inside the ROI. Cell 1 never
    /// changes, so a fit that good is more trustworthy than the adapted cells' best clone.
    pub drift_correction: bool,
    /// Seed of the clone sampler.
    pub seed: u64,
}
impl AisTrackerConfig {
    /// The reference's settings (3 cells, 250 clones, a = 0.15, 25x25 window) with a 20 px
    /// ROI and thresholds suited to each representation's affinity scale.
    pub fn new(representation: Representation) -> Self {
        let (weight_threshold, lost_threshold) = match representation {
            // NCC 0.6 / NCC 0.7
            Representation::Template => (0.8, 0.85),
            Representation::Histogram => (0.7, 0.45),
            Representation::Contour => (0.6, 0.3),
        };
        Self {
            representation,
            size: 25,
            clones: 250,
            cells: 3,
            search_radius: 20,
            mutation: Mutation::Fixed(0.15),
            weight_threshold,
            dynamics: None,
            lost_threshold,
            refine: true,
            contour_radius: 20.0,
            drift_correction: true,
            seed: 0,
        }
    }

    pub(super) fn validate(&self) -> Result<(), VisionError> {
        let bad = |m: &str| Err(VisionError::Config(m.to_string()));
        if self.size < 3 {
            return bad("window size must be at least 3 px");
        }
        if self.clones == 0 {
            return bad("need at least one clone");
        }
        if self.cells == 0 {
            return bad("need at least one memory cell");
        }
        let a = match self.mutation {
            Mutation::Fixed(a) => a,
            Mutation::Random { max } => max,
        };
        if !(0.0..=1.0).contains(&a) {
            return bad("mutation rate must be in [0, 1]");
        }
        if self.dynamics.is_some_and(|s| s.is_nan() || s <= 0.0) {
            return bad("dynamics scale must be positive");
        }
        if self.representation == Representation::Contour
            && self.contour_radius.partial_cmp(&1.0) != Some(std::cmp::Ordering::Greater)
        {
            return bad("contour radius must exceed 1 px");
        }
        Ok(())
    }
}
impl Default for AisTrackerConfig {
    fn default() -> Self {
        Self::new(Representation::Template)
    }
}
