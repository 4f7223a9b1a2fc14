//! The report's files: JSON, per-trial and per-axis CSV, and the stiffness plot.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::{Axis, Hand, ProtocolError, StiffnessReport, plot_stiffness};

/// Paths written by [`StiffnessReport::write_outputs`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OutputFiles {
    /// `report.json`.
    pub json: PathBuf,
    /// `trials.csv`.
    pub trials_csv: PathBuf,
    /// `per_axis.csv`.
    pub per_axis_csv: PathBuf,
    /// `stiffness.png`.
    pub plot: PathBuf,
}

impl StiffnessReport {
    /// The report as pretty JSON (non-finite numbers become `null`).
    pub fn to_json(&self) -> Result<String, ProtocolError> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    /// One CSV row per trial.
    pub fn trials_csv(&self) -> String {
        let mut out = String::from(
            "env,hand,axis,sign,magnitude_n,force_x_root_n,force_y_root_n,force_z_root_n,\
             disp_x_root_m,disp_y_root_m,disp_z_root_m,disp_along_force_m,reversed,\
             disp_along_force_heading_m,apparent_stiffness_n_per_m,nominal_error_m,\
             pelvis_tilt_deg,base_drift_m,fell\n",
        );
        for r in &self.trials {
            let [fx, fy, fz] = r.force_root_n;
            let [dx, dy, dz] = r.displacement_root_m;
            let _ = writeln!(
                out,
                "{},{},{},{},{},{fx},{fy},{fz},{dx},{dy},{dz},{},{},{},{},{},{},{},{}",
                r.env,
                r.trial.hand.name(),
                r.trial.axis.name(),
                r.trial.sign,
                r.trial.magnitude_n,
                r.displacement_along_force_m,
                r.reversed,
                r.displacement_along_force_heading_m,
                r.apparent_stiffness_n_per_m,
                r.nominal_error_m,
                r.pelvis_tilt_deg,
                r.base_drift_m,
                r.fell
            );
        }
        out
    }

    /// One CSV row per hand and axis.
    pub fn per_axis_csv(&self) -> String {
        let mut out = String::from(
            "hand,axis,n_trials,apparent_p5,apparent_p25,apparent_median,apparent_p75,\
             apparent_p95,max_displacement_m,analytic_pd\n",
        );
        for hand in Hand::ALL {
            for axis in Axis::ALL {
                let s = self.per_axis.get(hand).get(axis);
                let analytic = s.analytic_pd.map_or(String::new(), |a| a.to_string());
                let _ = writeln!(
                    out,
                    "{},{},{},{},{},{},{},{},{},{analytic}",
                    hand.name(),
                    axis.name(),
                    s.n_trials,
                    s.apparent_p5,
                    s.apparent_p25,
                    s.apparent_median,
                    s.apparent_p75,
                    s.apparent_p95,
                    s.max_displacement_m
                );
            }
        }
        out
    }

    /// Writes `report.json`, `trials.csv`, `per_axis.csv` and `stiffness.png` into `dir`.
    pub fn write_outputs(&self, dir: &Path) -> Result<OutputFiles, ProtocolError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| ProtocolError::Io {
                path,
                cause: source,
            }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let files = OutputFiles {
            json: dir.join("report.json"),
            trials_csv: dir.join("trials.csv"),
            per_axis_csv: dir.join("per_axis.csv"),
            plot: dir.join("stiffness.png"),
        };
        std::fs::write(&files.json, self.to_json()?).map_err(io(&files.json))?;
        std::fs::write(&files.trials_csv, self.trials_csv()).map_err(io(&files.trials_csv))?;
        std::fs::write(&files.per_axis_csv, self.per_axis_csv())
            .map_err(io(&files.per_axis_csv))?;
        plot_stiffness(self, &files.plot)?;
        Ok(files)
    }
}
