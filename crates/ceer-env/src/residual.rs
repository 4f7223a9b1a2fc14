//! Residuals on the EE–root command: what a Stage-2 high-level policy writes (paper III-D, Fig. 2;
//! spec §0). The frozen backbone sees `nominal + residual` in its usual command observation;
//! EE experts write the hand offsets, root policies the planar velocity and yaw rate, so the two
//! combine without arbitration.

use crate::commands::Command;

/// An additive residual on one environment's command (heading frame; m, m/s, rad/s).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CommandResidual {
    /// Hand position offsets `[left, right][x, y, z]` (m).
    pub hand_pos: [[f64; 3]; 2],
    /// Planar root velocity offset (m/s).
    pub lin_vel: [f64; 2],
    /// Yaw-rate offset (rad/s).
    pub yaw_rate: f64,
}

impl CommandResidual {
    /// The command sent to the backbone: `nominal` with the residual added (hand orientation and
    /// height pass through).
    pub fn apply(&self, nominal: &Command) -> Command {
        let mut sent = *nominal;
        for h in 0..2 {
            for d in 0..3 {
                sent.hand_pos[h][d] += self.hand_pos[h][d];
            }
        }
        sent.lin_vel[0] += self.lin_vel[0];
        sent.lin_vel[1] += self.lin_vel[1];
        sent.yaw_rate += self.yaw_rate;
        sent
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.hand_pos.iter().flatten().all(|x| x.is_finite())
            && self.lin_vel.iter().all(|x| x.is_finite())
            && self.yaw_rate.is_finite()
    }
}
