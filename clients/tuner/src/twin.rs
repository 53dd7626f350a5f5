//! The twin backend: one trial is one `npid sim` run (the same controller, plant, bus codec and
//! pre-centring, in virtual time, in-process), scored by [`crate::outcome::score`] (the hard
//! filters, J of eq. 21 and the archive's penalty, all from npid::metrics), as live trials are.

use dynamixel::Model;
use npid::config::Config;
use npid::metrics::RunMetrics;
use plant::JointParams;

use crate::outcome::{score, Outcome};
use crate::study::Study;

/// The plant and model every trial of a study runs on.
pub struct Twin {
    plant: JointParams,
    model: Model,
}

impl Twin {
    pub fn new(study: &Study) -> Result<Twin, String> {
        let plant = match &study.protocol.plant {
            Some(p) => JointParams::load(p).map_err(|e| e.to_string())?,
            None => lab::sim::fitted_wrist(),
        };
        let model = Model::from_name("XM430-W350").ok_or("XM430-W350 unknown to dynamixel")?;
        Ok(Twin { plant, model })
    }

    /// Runs and scores one trial with the given internal parameter values.
    pub fn evaluate(&self, study: &Study, internal: &[f64]) -> Outcome {
        let fail = Outcome::fail;
        let cfg: Config = match study.config_for(internal) {
            Ok(c) => c,
            Err(e) => return fail(format!("config refused: {e}")),
        };
        let p = &study.protocol;
        let run = match lab::sim::simulate(
            &cfg,
            self.plant.clone(),
            self.model,
            6,
            p.plant_seed,
            p.duration,
            p.initial_deg,
        ) {
            Ok(r) => r,
            Err(e) => return fail(format!("simulation error: {e}")),
        };
        let metrics = RunMetrics::compute(&run.samples, &cfg.metrics_context());
        score(study, metrics, run.trip)
    }
}
