//! `polecam pki init --out DIR`: a site's test PKI (TS 103 097 / IEEE 1609.2 explicit
//! certificates, ECDSA P-256): root → authorization authority → authorization tickets for the
//! pole (CPM 639, DENM 37) and the robot (CAM 36, DENM 37). For bench and field trials; a
//! production site takes its tickets from its C-ITS PKI (EU CCMS) instead.

use std::path::PathBuf;

use anyhow::anyhow;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    action: Action,
}

#[derive(clap::Subcommand)]
enum Action {
    /// Write root.cert, aa.cert, pole.cert/.key, robot.cert/.key into DIR (certificates in
    /// COER; keys as the raw 32-byte P-256 scalar, mode 0600).
    Init {
        #[arg(long)]
        out: PathBuf,
        /// Validity from now, in days (at most 2730).
        #[arg(long, default_value_t = 365)]
        days: u16,
        /// Restrict the AA and tickets to a circle: LAT,LON,RADIUS_M.
        #[arg(long, value_name = "LAT,LON,RADIUS_M")]
        region: Option<String>,
    },
}

pub fn run(a: Args) -> anyhow::Result<()> {
    match a.action {
        Action::Init { out, days, region } => {
            if !(1..=2730).contains(&days) {
                return Err(anyhow!(
                    "--days {days}: must be 1..2730 (the validity is counted in hours, at most 65535)"
                ));
            }
            let region = match region {
                None => None,
                Some(r) => {
                    let v: Vec<f64> = r
                        .split(',')
                        .map(|x| x.trim().parse::<f64>())
                        .collect::<Result<_, _>>()
                        .map_err(|e| anyhow!("--region '{r}': {e}"))?;
                    match v[..] {
                        [lat, lon, radius_m]
                            if lat.abs() <= 90.0 && lon.abs() <= 180.0 && (1.0..=65_535.0).contains(&radius_m) =>
                        {
                            Some(v2x::security::CircularRegion { lat_deg: lat, lon_deg: lon, radius_m })
                        }
                        _ => {
                            return Err(anyhow!(
                                "--region '{r}': expected LAT,LON,RADIUS_M with a radius of 1..65535 m"
                            ))
                        }
                    }
                }
            };
            let now = v2x::TimestampIts::from_system_time(std::time::SystemTime::now());
            // Valid from an hour ago, so that a receiver whose clock lags a little accepts it.
            let from = v2x::TimestampIts(now.0.saturating_sub(3_600_000));
            let files = v2x::security::init_test_pki(&out, from, days, region).map_err(|e| anyhow!(e))?;
            for f in files {
                println!("{}", f.display());
            }
            Ok(())
        }
    }
}
