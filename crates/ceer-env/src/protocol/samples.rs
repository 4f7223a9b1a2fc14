//! The window sums a run collects: EE positions in the measurement and pre-ramp windows, the
//! pelvis pose, the baseline's joints, and the falls.

use ceer_sim::batch::{Data, State};

use super::frames::{PelvisPose, ee_pos_root};
use super::{EePoint, Hand, Hands};

/// Window sums collected during the run.
pub(super) struct Samples {
    /// `[env * 2 + hand]`, root frame, measurement window.
    pub(super) ee_measure: Vec<[f64; 3]>,
    /// `[env * 2 + hand]`, heading frame, measurement window.
    pub(super) ee_measure_heading: Vec<[f64; 3]>,
    /// `[env * 2 + hand]`, root frame, pre-ramp window.
    pub(super) ee_pre: Vec<[f64; 3]>,
    /// Per environment: pelvis position in the world, measurement window.
    pub(super) base_measure: Vec<[f64; 3]>,
    /// Per environment: pelvis tilt (deg), measurement window.
    pub(super) tilt_measure: Vec<f64>,
    /// Baseline environment's joint positions, measurement window.
    pub(super) q_baseline: Vec<f64>,
    pub(super) n_measure: usize,
    pub(super) n_pre: usize,
    pub(super) fell: Vec<bool>,
}

impl Samples {
    pub(super) fn new(n_envs: usize, n_joints: usize) -> Self {
        Self {
            ee_measure: vec![[0.0; 3]; 2 * n_envs],
            ee_measure_heading: vec![[0.0; 3]; 2 * n_envs],
            ee_pre: vec![[0.0; 3]; 2 * n_envs],
            base_measure: vec![[0.0; 3]; n_envs],
            tilt_measure: vec![0.0; n_envs],
            q_baseline: vec![0.0; n_joints],
            n_measure: 0,
            n_pre: 0,
            fell: vec![false; n_envs],
        }
    }

    /// Adds the state in `data` (kinematics current) to the measurement or pre-ramp window.
    pub(super) fn add(
        &mut self,
        measured: bool,
        state: &State,
        data: &Data,
        ee: &Hands<EePoint>,
        b: usize,
    ) {
        let add3 = |sum: &mut [f64; 3], p: [f64; 3]| *sum = std::array::from_fn(|c| sum[c] + p[c]);
        let n = self.fell.len();
        if measured {
            self.n_measure += 1;
            for env in 0..n {
                let pelvis = PelvisPose::of(data, env);
                for hand in Hand::ALL {
                    let (root, heading) = pelvis.ee_root_and_heading(data, env, ee.get(hand));
                    add3(&mut self.ee_measure[env * 2 + hand as usize], root);
                    add3(
                        &mut self.ee_measure_heading[env * 2 + hand as usize],
                        heading,
                    );
                }
                add3(&mut self.base_measure[env], pelvis.pos_world.to_array());
                self.tilt_measure[env] += pelvis.tilt_deg();
            }
            for (j, q) in self.q_baseline.iter_mut().enumerate() {
                *q += f64::from(state.q[state.at(j, b)]);
            }
        } else {
            self.n_pre += 1;
            for env in 0..n {
                for hand in Hand::ALL {
                    let p = ee_pos_root(data, env, ee.get(hand));
                    add3(&mut self.ee_pre[env * 2 + hand as usize], p);
                }
            }
        }
    }
}
