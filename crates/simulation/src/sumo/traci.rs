//! A TraCI client: the commands the closed loop needs, over SUMO's TCP protocol (SUMO
//! documentation, "TraCI/Protocol": big-endian, a message is a 4-byte length then commands,
//! each command `[len u8][id u8][content]`, or `[0][len u32][id]` when longer than 255; every
//! command is answered by a status response and, for a query, a response command).
//!
//! A reply holds the status responses of all the message's commands first, then their
//! results in order (as SUMO's own Python client reads them); a simulation step ends the
//! message (SUMO answers it at once). Each step is one round trip: the signal state and the
//! step, answered by a context subscription that carries every vehicle.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};

const CMD_GETVERSION: u8 = 0x00;
const CMD_SIMSTEP: u8 = 0x02;
const CMD_CLOSE: u8 = 0x7F;
const CMD_GET_VEHICLE: u8 = 0xa4;
const CMD_SET_TL: u8 = 0xc2;
const CMD_SUBSCRIBE_JUNCTION_CONTEXT: u8 = 0x89;
const VAR_SPEED: u8 = 0x40;
const VAR_POSITION: u8 = 0x42;
const VAR_ANGLE: u8 = 0x43;
const VAR_ROAD_ID: u8 = 0x50;
const VAR_LANEPOSITION: u8 = 0x56;
/// The speed the vehicle wants on its lane: the lane's limit × its speed factor (SUMO's
/// `vehicle.getAllowedSpeed`).
const VAR_ALLOWED_SPEED: u8 = 0xb7;
const TL_RED_YELLOW_GREEN_STATE: u8 = 0x20;
const TYPE_POSITION2D: u8 = 0x01;
const TYPE_DOUBLE: u8 = 0x0B;
const TYPE_STRING: u8 = 0x0C;
/// What the loop reads of every vehicle each step.
const VARS: [u8; 6] = [VAR_POSITION, VAR_SPEED, VAR_ANGLE, VAR_ROAD_ID, VAR_LANEPOSITION, VAR_ALLOWED_SPEED];
const RTYPE_OK: u8 = 0x00;

/// What the loop reads of one vehicle each step.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleState {
    pub id: String,
    pub x_m: f64,
    pub y_m: f64,
    pub speed_mps: f64,
    /// Degrees clockwise from North (SUMO's navigational angle).
    pub angle_deg: f64,
    pub road: String,
    pub lane_pos_m: f64,
    /// The fastest it will go here: its lane's limit × its own speed factor.
    pub allowed_speed_mps: f64,
}

pub struct Traci {
    stream: TcpStream,
    out: Vec<u8>,
    input: Vec<u8>,
}

impl Traci {
    /// Connects to a SUMO started with `--remote-port port`, retrying while it starts.
    pub fn connect(port: u16, timeout: Duration) -> anyhow::Result<Self> {
        let deadline = Instant::now() + timeout;
        let stream = loop {
            match TcpStream::connect(("127.0.0.1", port)) {
                Ok(s) => break s,
                // SUMO opens the port once it has read the network.
                Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(50)),
                Err(e) => return Err(e).with_context(|| format!("no SUMO answered on TraCI port {port}")),
            }
        };
        stream.set_nodelay(true)?;
        stream.set_read_timeout(Some(Duration::from_secs(60)))?;
        let mut t = Self { stream, out: Vec::with_capacity(4096), input: Vec::with_capacity(1 << 16) };
        t.begin();
        t.command(CMD_GETVERSION, |_| {});
        let mut r = t.exchange()?;
        r.status(CMD_GETVERSION)?;
        Ok(t)
    }

    fn begin(&mut self) {
        self.out.clear();
        self.out.extend_from_slice(&[0, 0, 0, 0]);
    }

    /// Appends one command; `content` writes its body.
    fn command(&mut self, id: u8, content: impl FnOnce(&mut Vec<u8>)) {
        let mut body = Vec::new();
        content(&mut body);
        if body.len() + 2 <= 255 {
            self.out.push((body.len() + 2) as u8);
        } else {
            self.out.push(0);
            self.out.extend_from_slice(&((body.len() + 6) as u32).to_be_bytes());
        }
        self.out.push(id);
        self.out.extend_from_slice(&body);
    }

    fn exchange(&mut self) -> anyhow::Result<Reply<'_>> {
        let n = self.out.len() as u32;
        self.out[..4].copy_from_slice(&n.to_be_bytes());
        self.stream.write_all(&self.out).context("TraCI: write")?;
        let mut len = [0u8; 4];
        self.stream.read_exact(&mut len).context("TraCI: SUMO closed the connection")?;
        let total = u32::from_be_bytes(len) as usize;
        if total < 4 {
            bail!("TraCI: a reply of {total} bytes");
        }
        self.input.resize(total - 4, 0);
        self.stream.read_exact(&mut self.input).context("TraCI: read")?;
        Ok(Reply { b: &self.input, at: 0 })
    }

    /// Subscribes to every vehicle within `range_m` of junction `junction` (a context
    /// subscription: each step's reply then carries all of them with position, speed, angle,
    /// road and lane position, so that a step is one round trip).
    pub fn subscribe_vehicles_around(&mut self, junction: &str, range_m: f64) -> anyhow::Result<()> {
        self.begin();
        self.command(CMD_SUBSCRIBE_JUNCTION_CONTEXT, |b| {
            b.extend_from_slice(&0.0f64.to_be_bytes());
            b.extend_from_slice(&1e9f64.to_be_bytes());
            put_string(b, junction);
            b.push(CMD_GET_VEHICLE);
            b.extend_from_slice(&range_m.to_be_bytes());
            b.push(VARS.len() as u8);
            b.extend_from_slice(&VARS);
        });
        let mut r = self.exchange()?;
        r.status(CMD_SUBSCRIBE_JUNCTION_CONTEXT)
    }

    /// Sets the signal `tl` to `state` (when given), advances the simulation to `t_s` and
    /// returns the subscribed vehicles then.
    pub fn step(&mut self, t_s: f64, tl: Option<(&str, &str)>, out: &mut Vec<VehicleState>) -> anyhow::Result<()> {
        self.begin();
        if let Some((tl_id, state)) = tl {
            self.command(CMD_SET_TL, |b| {
                b.push(TL_RED_YELLOW_GREEN_STATE);
                put_string(b, tl_id);
                b.push(TYPE_STRING);
                put_string(b, state);
            });
        }
        self.command(CMD_SIMSTEP, |b| b.extend_from_slice(&t_s.to_be_bytes()));
        let mut r = self.exchange()?;
        if tl.is_some() {
            r.status(CMD_SET_TL)?;
        }
        r.status(CMD_SIMSTEP)?;
        out.clear();
        let subscriptions = r.i32()?;
        for _ in 0..subscriptions {
            let id = r.command_header()?;
            if id != CMD_SUBSCRIBE_JUNCTION_CONTEXT + 0x10 {
                bail!("TraCI: subscription result {id:#04x}, expected a junction context");
            }
            let _junction = r.string()?;
            let _domain = r.u8()?;
            let vars = r.u8()?;
            let objects = r.i32()?;
            for _ in 0..objects {
                let mut v = VehicleState {
                    id: r.string()?,
                    x_m: 0.0,
                    y_m: 0.0,
                    speed_mps: 0.0,
                    angle_deg: 0.0,
                    road: String::new(),
                    lane_pos_m: 0.0,
                    allowed_speed_mps: f64::INFINITY,
                };
                for _ in 0..vars {
                    let var = r.u8()?;
                    let status = r.u8()?;
                    if status != RTYPE_OK {
                        let t = r.u8()?;
                        let msg = if t == TYPE_STRING { r.string()? } else { String::new() };
                        bail!("TraCI: variable {var:#04x} of {}: {msg}", v.id);
                    }
                    match r.u8()? {
                        TYPE_POSITION2D => (v.x_m, v.y_m) = (r.f64()?, r.f64()?),
                        TYPE_STRING => v.road = r.string()?,
                        TYPE_DOUBLE => {
                            let x = r.f64()?;
                            match var {
                                VAR_SPEED => v.speed_mps = x,
                                VAR_ANGLE => v.angle_deg = x,
                                VAR_ALLOWED_SPEED => v.allowed_speed_mps = x,
                                _ => v.lane_pos_m = x,
                            }
                        }
                        t => bail!("TraCI: variable {var:#04x} of type {t:#04x}"),
                    }
                }
                out.push(v);
            }
        }
        Ok(())
    }

    /// Ends the simulation (SUMO writes its outputs and exits).
    pub fn close(mut self) -> anyhow::Result<()> {
        self.begin();
        self.command(CMD_CLOSE, |_| {});
        let mut r = self.exchange()?;
        r.status(CMD_CLOSE)
    }
}

fn put_string(b: &mut Vec<u8>, s: &str) {
    b.extend_from_slice(&(s.len() as i32).to_be_bytes());
    b.extend_from_slice(s.as_bytes());
}

/// A cursor over one reply.
struct Reply<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reply<'_> {
    fn take(&mut self, n: usize) -> anyhow::Result<&[u8]> {
        let s =
            self.b.get(self.at..self.at + n).ok_or_else(|| anyhow!("TraCI: reply cut short at byte {}", self.at))?;
        self.at += n;
        Ok(s)
    }

    fn u8(&mut self) -> anyhow::Result<u8> {
        Ok(self.take(1)?[0])
    }

    fn i32(&mut self) -> anyhow::Result<i32> {
        Ok(i32::from_be_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }

    fn f64(&mut self) -> anyhow::Result<f64> {
        Ok(f64::from_be_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }

    fn string(&mut self) -> anyhow::Result<String> {
        let n = self.i32()?;
        let n = usize::try_from(n).map_err(|_| anyhow!("TraCI: a string of length {n}"))?;
        Ok(String::from_utf8_lossy(self.take(n)?).into_owned())
    }

    /// A command's length prefix; returns the command id.
    fn command_header(&mut self) -> anyhow::Result<u8> {
        let len = self.u8()?;
        if len == 0 {
            self.i32()?;
        }
        self.u8()
    }

    /// The status response of command `id`: an error names SUMO's description.
    fn status(&mut self, id: u8) -> anyhow::Result<()> {
        let got = self.command_header()?;
        let result = self.u8()?;
        let description = self.string()?;
        if got != id {
            bail!("TraCI: status of command {got:#04x}, expected {id:#04x}");
        }
        if result != RTYPE_OK {
            bail!("TraCI: SUMO refused command {id:#04x}: {description}");
        }
        Ok(())
    }
}
