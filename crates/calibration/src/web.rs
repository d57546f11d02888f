//! `polecam calibrate --interactive`: a small page on 127.0.0.1 that shows the frame, takes
//! clicks for the two ends of the reference line and the vehicle's pixel at each GPS point
//! (its distance shown beside it), fits live, and saves the calibration file.

use std::io::Cursor;
use std::path::PathBuf;

use opencv::core as cv;
use opencv::imgcodecs;
use opencv::prelude::*;
use serde::Deserialize;
use tiny_http::{Header, Method, Response, Server};

use v2x::geo::geodesic_distance_m;

use crate::gps::GpsPoint;
use crate::wizard::{self, WizardInput};

pub struct Session {
    pub camera: String,
    pub frame: cv::Mat,
    pub image_size: (u32, u32),
    pub origin: (f64, f64),
    pub points: Vec<GpsPoint>,
    pub out: PathBuf,
    pub report_dir: Option<PathBuf>,
    pub inputs: Vec<String>,
    pub max_line_offset_px: f64,
    /// `--lane-width` and `--road-lanes`, as the batch wizard takes them.
    pub lane_width_m: Option<f64>,
    pub road_lanes: Option<(i32, i32)>,
}

#[derive(Deserialize)]
struct Clicks {
    line: Vec<[f64; 2]>,
    /// One entry per GPS point, in order: its pixel, or null while not clicked yet.
    pixels: Vec<Option<[f64; 2]>>,
}

const PAGE: &str = include_str!("web_page.html");

fn json(v: serde_json::Value, status: u16) -> Response<Cursor<Vec<u8>>> {
    Response::from_data(v.to_string().into_bytes())
        .with_status_code(status)
        .with_header(Header::from_bytes(&b"Content-Type"[..], &b"application/json"[..]).expect("static header"))
}

impl Session {
    fn input(&self, c: &Clicks) -> Result<WizardInput, String> {
        if c.pixels.len() != self.points.len() {
            return Err(format!("{} pixels for {} GPS points", c.pixels.len(), self.points.len()));
        }
        let points = self
            .points
            .iter()
            .zip(&c.pixels)
            .map(|(p, px)| GpsPoint { pixel: px.map(|q| (q[0], q[1])), ..p.clone() })
            .collect();
        Ok(WizardInput {
            camera: self.camera.clone(),
            image_size: self.image_size,
            line: c.line.iter().map(|p| (p[0], p[1])).collect(),
            origin: self.origin,
            points,
            max_line_offset_px: self.max_line_offset_px,
            inputs: self.inputs.clone(),
            method: "interactive".into(),
            lane_width_m: self.lane_width_m,
            road_lanes: self.road_lanes,
            notes: None,
        })
    }
}

/// Serves until the calibration is saved. Prints the URL on stdout first.
pub fn serve(session: Session, port: u16) -> anyhow::Result<PathBuf> {
    let server = Server::http(("127.0.0.1", port)).map_err(|e| anyhow::anyhow!("--port {port}: {e}"))?;
    let addr = server.server_addr().to_ip().ok_or_else(|| anyhow::anyhow!("no IP address"))?;
    {
        use std::io::Write;
        let mut out = std::io::stdout();
        let _ = writeln!(out, "calibration wizard on http://{addr}/ (Ctrl-C to abort)").and_then(|_| out.flush());
    }
    let mut jpeg = cv::Vector::<u8>::new();
    imgcodecs::imencode(".jpg", &session.frame, &mut jpeg, &cv::Vector::new())?;
    let jpeg = jpeg.to_vec();
    let points_json: Vec<serde_json::Value> = session
        .points
        .iter()
        .map(|p| serde_json::json!({"line": p.line, "lat": p.lat_deg, "lon": p.lon_deg, "distance_m": geodesic_distance_m(session.origin.0, session.origin.1, p.lat_deg, p.lon_deg)}))
        .collect();
    for mut req in server.incoming_requests() {
        let url = req.url().to_string();
        let response = match (req.method(), url.as_str()) {
            (Method::Get, "/") => Response::from_string(PAGE).with_header(
                Header::from_bytes(&b"Content-Type"[..], &b"text/html; charset=utf-8"[..]).expect("static header"),
            ),
            (Method::Get, "/frame.jpg") => Response::from_data(jpeg.clone())
                .with_header(Header::from_bytes(&b"Content-Type"[..], &b"image/jpeg"[..]).expect("static header")),
            (Method::Get, "/session") => json(
                serde_json::json!({"camera": session.camera, "width": session.image_size.0, "height": session.image_size.1, "points": points_json}),
                200,
            ),
            (Method::Post, "/fit") | (Method::Post, "/save") => {
                let mut body = String::new();
                let _ = req.as_reader().read_to_string(&mut body);
                let save = url == "/save";
                match serde_json::from_str::<Clicks>(&body).map_err(|e| e.to_string()).and_then(|c| session.input(&c)) {
                    Err(e) => json(serde_json::json!({"error": format!("bad request: {e}")}), 400),
                    Ok(input) => match wizard::compute(&input) {
                        Err(e) => json(serde_json::json!({"error": e.to_string()}), 200),
                        Ok(o) => {
                            let mut v = serde_json::to_value(&o).unwrap_or_default();
                            if save {
                                match crate::report::write_outputs(
                                    &o,
                                    &session.out,
                                    session.report_dir.as_deref(),
                                    Some(&session.frame),
                                ) {
                                    Ok(files) => {
                                        v["saved"] = serde_json::json!(files
                                            .iter()
                                            .map(|f| f.display().to_string())
                                            .collect::<Vec<_>>());
                                        let _ = req.respond(json(v, 200));
                                        return Ok(session.out.clone());
                                    }
                                    Err(e) => v["error"] = serde_json::json!(format!("save: {e:#}")),
                                }
                            }
                            json(v, 200)
                        }
                    },
                }
            }
            _ => json(serde_json::json!({"error": "not found"}), 404),
        };
        let _ = req.respond(response);
    }
    Err(anyhow::anyhow!("server stopped before the calibration was saved"))
}
