//! `fuzz-decoders`: feeds random and mutated inputs to every parser of untrusted input and
//! counts panics — caught or not, including those that `v2x::guard` turns into rejections.
//!
//! Why not `cargo fuzz`: libFuzzer needs nightly and sanitizer runtimes that CI does not have;
//! this runs on stable, is deterministic for a seed, and the same binary gives CI's short pass
//! and the ≥ 10⁶-per-decoder run of `bench/fuzz.sh`. Mutations follow the usual AFL/libFuzzer
//! set (bit flip, byte set, "interesting" values, insert, delete, duplicate, truncate, splice
//! with another seed), applied 1–8 times to seeds that decode (`v2x::{cam,cpm,denm}::sample_*`, the repo's
//! configs and calibration files), so that most inputs get deep into each parser.
//!
//! Usage: `fuzz-decoders [--inputs N] [--seed S] [--only NAME] [--json FILE]`. Exit status 1
//! when any target panicked; the first panicking input of each target is printed in hex.

use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use v2x::framing::{frame_into, frame_to_area_into, AreaShape, Framing, Gbc, GeoArea, GnSource, MessageKind};
use v2x::message::{decode_datagram, decode_message, RejectKind};
use v2x::{GeoPosition, TimestampIts};

static PANICS: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static LAST_PANIC: RefCell<String> = const { RefCell::new(String::new()) };
}

/// The workspace's one seeded PRNG (xoshiro256++ from `rand_xoshiro`, as the simulations
/// use): reproducible for a seed.
struct Rng(rand_xoshiro::Xoshiro256PlusPlus);
impl Rng {
    fn new(seed: u64) -> Self {
        use rand_xoshiro::rand_core::SeedableRng;
        Self(rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed))
    }
    fn next(&mut self) -> u64 {
        use rand_xoshiro::rand_core::Rng as _;
        self.0.next_u64()
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn byte(&mut self) -> u8 {
        self.next() as u8
    }
}

const INTERESTING: [u8; 9] = [0x00, 0x01, 0x7f, 0x80, 0xff, 0xfe, 0x10, 0x40, 0x20];

fn mutate(rng: &mut Rng, seeds: &[Vec<u8>], out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&seeds[rng.below(seeds.len())]);
    for _ in 0..1 + rng.below(8) {
        let n = out.len();
        match rng.below(9) {
            0 if n > 0 => {
                let i = rng.below(n);
                out[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                out[i] = rng.byte();
            }
            2 if n > 0 => {
                let i = rng.below(n);
                out[i] = INTERESTING[rng.below(INTERESTING.len())];
            }
            3 => {
                let at = rng.below(n + 1);
                let k = 1 + rng.below(16);
                let bytes: Vec<u8> = (0..k).map(|_| rng.byte()).collect();
                out.splice(at..at, bytes);
            }
            4 if n > 0 => {
                let at = rng.below(n);
                let k = 1 + rng.below((n - at).min(32));
                out.drain(at..at + k);
            }
            5 if n > 0 => {
                let at = rng.below(n);
                let k = 1 + rng.below((n - at).min(32));
                let piece = out[at..at + k].to_vec();
                let to = rng.below(n + 1);
                out.splice(to..to, piece);
            }
            6 => out.truncate(rng.below(n + 1)),
            7 => {
                let other = &seeds[rng.below(seeds.len())];
                let from = rng.below(other.len() + 1);
                let at = rng.below(n + 1);
                out.truncate(at);
                out.extend_from_slice(&other[from..]);
            }
            _ if n > 1 => {
                // A 16-bit field set to an extreme (lengths, ports, counts).
                let i = rng.below(n - 1);
                let v: u16 = [0, 1, 0x7fff, 0x8000, 0xffff][rng.below(5)];
                out[i..i + 2].copy_from_slice(&v.to_be_bytes());
            }
            _ => {}
        }
    }
}

/// Random bytes; half of them start with the first byte(s) of a seed, so that framing
/// dispatch lets them through to the deeper parsers.
fn random(rng: &mut Rng, seeds: &[Vec<u8>], out: &mut Vec<u8>) {
    out.clear();
    let len = rng.below(400);
    if rng.below(2) == 0 {
        let s = &seeds[rng.below(seeds.len())];
        out.extend_from_slice(&s[..s.len().min(1 + rng.below(12))]);
    }
    while out.len() < len {
        out.push(rng.byte());
    }
}

/// Outcome of one input: accepted, rejected (a clean error); panics are counted by the hook.
type Target = Box<dyn Fn(&[u8]) -> bool>;

struct Report {
    name: &'static str,
    inputs: u64,
    accepted: u64,
    rejected: u64,
    panics: u64,
    ns_per_input: f64,
    first_panic: Option<(String, String)>,
}

fn run_target(name: &'static str, seeds: &[Vec<u8>], target: &Target, inputs: u64, seed: u64) -> Report {
    let mut rng = Rng::new(seed ^ (name.len() as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let mut buf = Vec::with_capacity(4096);
    let (mut accepted, mut rejected, mut panics) = (0, 0, 0);
    let mut first_panic = None;
    // Every seed itself must be accepted, or the mutations start from nothing.
    for (i, s) in seeds.iter().enumerate() {
        if !matches!(std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| target(s))), Ok(true)) {
            eprintln!("{name}: seed {i} is not accepted by its own parser (for the config seeds: does `polecam check --config configs/demo.toml` pass here, with the shared assets beside the repository?)");
            std::process::exit(2);
        }
    }
    let t0 = Instant::now();
    for i in 0..inputs {
        if i % 2 == 0 {
            random(&mut rng, seeds, &mut buf);
        } else {
            mutate(&mut rng, seeds, &mut buf);
        }
        let before = PANICS.load(Ordering::Relaxed);
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| target(&buf))) {
            Ok(true) => accepted += 1,
            Ok(false) => rejected += 1,
            Err(_) => rejected += 1,
        }
        if PANICS.load(Ordering::Relaxed) != before {
            panics += 1;
            if first_panic.is_none() {
                let hex: String = buf.iter().map(|b| format!("{b:02x}")).collect();
                first_panic = Some((LAST_PANIC.with(|p| p.borrow().clone()), hex));
            }
        }
    }
    let ns = t0.elapsed().as_nanos() as f64 / inputs.max(1) as f64;
    Report { name, inputs, accepted, rejected, panics, ns_per_input: ns, first_panic }
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| {
        eprintln!("{}: {e}", path.display());
        std::process::exit(2)
    })
}

fn targets(repo: &Path) -> Vec<(&'static str, Vec<Vec<u8>>, Target)> {
    let src = GnSource::new(0x1b21_000b, 15, GeoPosition::new(52.2681, 10.519));
    let area =
        GeoArea { shape: AreaShape::Circle, lat_deg: 52.267, lon_deg: 10.521, a_m: 500.0, b_m: 500.0, angle_deg: 0.0 };
    let rect = GeoArea { shape: AreaShape::Rectangle, b_m: 40.0, angle_deg: 30.0, ..area };
    let cam = v2x::cam::encode_cam(&v2x::cam::sample_cam()).expect("sample CAM encodes");
    let cpms: Vec<Vec<u8>> = [0, 1, 7, 30]
        .iter()
        .flat_map(|&n| {
            let c = v2x::cpm::sample_cpm(n);
            [v2x::cpm::CpmEncoding::Conformant, v2x::cpm::CpmEncoding::Asn1cCompat]
                .map(|e| v2x::cpm::encode_cpm(&c, e).expect("sample CPM encodes"))
        })
        .collect();
    let denms: Vec<Vec<u8>> = [v2x::denm::DenmVersion::V1, v2x::denm::DenmVersion::V2]
        .map(|v| v2x::denm::encode_denm(&v2x::denm::sample_denm(v)).expect("sample DENM encodes"))
        .to_vec();
    let framed = |framing: Framing, areas: bool| -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let msgs = std::iter::once((MessageKind::Cam, &cam))
            .chain(cpms.iter().map(|c| (MessageKind::Cpm, c)))
            .chain(denms.iter().map(|d| (MessageKind::Denm, d)));
        for (kind, m) in msgs {
            let mut b = Vec::new();
            frame_into(&mut b, framing, kind, m, &src, TimestampIts(700_000_000_000)).expect("frames");
            out.push(b);
            if areas {
                for a in [&area, &rect] {
                    let mut b = Vec::new();
                    frame_to_area_into(
                        &mut b,
                        framing,
                        kind,
                        m,
                        &src,
                        TimestampIts(7),
                        Some(Gbc { area: a, sequence_number: 7 }),
                    )
                    .expect("frames");
                    out.push(b);
                }
            }
        }
        out
    };
    let text = |p: &str| -> Vec<Vec<u8>> { vec![read(&repo.join(p))] };
    let utf8 = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    let is_clean = |r: &Result<v2x::message::Received<'_>, v2x::message::Rejected>| match r {
        Ok(_) => true,
        Err(e) if e.kind == RejectKind::DecoderPanic => panic!("decoder panic caught by the guard: {}", e.detail),
        Err(_) => false,
    };
    let message = move |kind: MessageKind| -> Target {
        Box::new(move |b: &[u8]| match v2x::guard::quietly(|| decode_message(kind, b)) {
            Ok(r) => r.is_ok(),
            Err(v2x::guard::Panicked) => panic!("{kind:?} decoder panicked"),
        })
    };
    let repo_cfg = repo.join("configs/demo.toml");
    let repo_robot = repo.join("configs/robot.toml");
    let repo_cal = repo.join("calibration/left.toml");
    let repo_csv = repo.join("calibration/left-points.csv");
    // Signed GN packets (TS 103 097) from a throw-away PKI: full certificate and digest signers.
    let pki_dir = std::env::temp_dir().join(format!("fuzz-pki-{}", std::process::id()));
    let now = TimestampIts(700_000_100_000);
    v2x::security::init_test_pki(&pki_dir, TimestampIts(700_000_000_000), 30, None).expect("test PKI");
    let mut pole = v2x::security::SigningIdentity::load(&pki_dir.join("pole.cert"), &pki_dir.join("pole.key"))
        .expect("pole ticket");
    let verifier = v2x::security::Verifier::from_certificates(
        ["root.cert", "aa.cert"].map(|f| v2x::security::Certificate::load(&pki_dir.join(f)).expect("CA")).to_vec(),
    );
    let _ = std::fs::remove_dir_all(&pki_dir);
    let signed: Vec<Vec<u8>> = framed(Framing::Gn, true)
        .iter()
        .enumerate()
        .map(|(i, gn)| {
            let mut out = vec![0x12, gn[1], gn[2], gn[3]];
            pole.sign_into(&mut out, &gn[4..], v2x::security::PSID_CPM, TimestampIts(now.0 + 300 * i as u64), None);
            out
        })
        .collect();
    vec![
        (
            "secured-gn",
            signed,
            Box::new(move |b: &[u8]| match v2x::framing::unframe(b) {
                Ok(u) => u.secured.as_ref().is_some_and(|v| {
                    let _ = verifier.verify(v, v2x::security::PSID_CPM, None);
                    true
                }),
                Err(_) => false,
            }),
        ),
        ("gn", framed(Framing::Gn, true), Box::new(move |b: &[u8]| v2x::framing::unframe(b).is_ok()) as Target),
        ("btp", framed(Framing::BtpB, false), Box::new(move |b: &[u8]| v2x::framing::unframe(b).is_ok())),
        (
            "datagram",
            [framed(Framing::Gn, true), framed(Framing::BtpB, false), framed(Framing::Uper, false)].concat(),
            Box::new(move |b: &[u8]| is_clean(&decode_datagram(b))),
        ),
        ("cpm", cpms.clone(), message(MessageKind::Cpm)),
        ("cam", vec![cam.clone()], message(MessageKind::Cam)),
        ("denm", denms.clone(), message(MessageKind::Denm)),
        (
            "merge",
            vec![
                br#"{"merge":true,"camera":"gate","track_id":3,"t_unix_ms":1797206400123}"#.to_vec(),
                br#"{"merge": false}"#.to_vec(),
            ],
            Box::new(|b: &[u8]| v2x::merge::MergeSignal::parse(b).is_ok()),
        ),
        (
            "polecam-config",
            text("configs/demo.toml"),
            Box::new(move |b: &[u8]| polecam::config::Config::from_toml(&utf8(b), &repo_cfg).is_ok()),
        ),
        (
            "calibration",
            text("calibration/left.toml"),
            Box::new(move |b: &[u8]| {
                polecam::geometry::calibration::Calibration::from_toml(&utf8(b), &repo_cal).is_ok()
            }),
        ),
        (
            "robot-config",
            text("configs/robot.toml"),
            Box::new(move |b: &[u8]| moderator::config::RobotConfig::from_toml(&utf8(b), &repo_robot).is_ok()),
        ),
        (
            "gps-csv",
            text("calibration/left-points.csv"),
            Box::new(move |b: &[u8]| calibration::gps::parse_csv(&utf8(b), &repo_csv).is_ok()),
        ),
        // Not ours, and not in the default run: the `geonetworking` crate's own decoder, which
        // `v2x` no longer uses on receive. It panics on some inputs, so it shows that this
        // harness finds panics (`--only geonetworking-crate`).
        (
            REFERENCE_TARGET,
            framed(Framing::Gn, true),
            Box::new(|b: &[u8]| {
                use c_its_parser::gn::Decode as _;
                c_its_parser::gn::Packet::decode(b).is_ok()
            }),
        ),
    ]
}

/// The known-panicking reference decoder, run only when asked for by name.
const REFERENCE_TARGET: &str = "geonetworking-crate";

fn main() -> anyhow::Result<()> {
    let mut inputs = 100_000u64;
    let mut seed = 0x5eed_u64;
    let mut only: Option<String> = None;
    let mut json: Option<PathBuf> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |what: &str| args.next().ok_or_else(|| anyhow::anyhow!("{what} needs a value"));
        match a.as_str() {
            "--inputs" => inputs = value("--inputs")?.parse()?,
            "--seed" => seed = value("--seed")?.parse()?,
            "--only" => only = Some(value("--only")?),
            "--json" => json = Some(value("--json")?.into()),
            other => anyhow::bail!("unknown argument '{other}' (--inputs N, --seed S, --only NAME, --json FILE)"),
        }
    }
    // Install v2x's quiet hook first, then replace it with one that counts every panic — also
    // those the guard would hide — and keeps the message for the report.
    let _ = v2x::guard::quietly(|| ());
    std::panic::set_hook(Box::new(|info| {
        PANICS.fetch_add(1, Ordering::Relaxed);
        LAST_PANIC.with(|p| *p.borrow_mut() = info.to_string());
    }));
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut reports = Vec::new();
    for (name, seeds, target) in targets(&repo) {
        let wanted = match only.as_deref() {
            Some(o) => o == name,
            None => name != REFERENCE_TARGET,
        };
        if !wanted {
            continue;
        }
        let r = run_target(name, &seeds, &target, inputs, seed);
        eprintln!(
            "{:<15} {:>9} inputs  {:>8} accepted  {:>9} rejected  {} panics  {:.2} µs/input",
            r.name,
            r.inputs,
            r.accepted,
            r.rejected,
            r.panics,
            r.ns_per_input / 1e3
        );
        if let Some((msg, hex)) = &r.first_panic {
            eprintln!("  first panic: {msg}\n  input: {hex}");
        }
        reports.push(r);
    }
    let total_panics: u64 = reports.iter().map(|r| r.panics).sum();
    if let Some(path) = json {
        let v: Vec<_> = reports
            .iter()
            .map(|r| {
                serde_json::json!({"target": r.name, "inputs": r.inputs, "accepted": r.accepted, "rejected": r.rejected,
                    "panics": r.panics, "us_per_input": r.ns_per_input / 1e3, "first_panic": r.first_panic.as_ref().map(|p| &p.0)})
            })
            .collect();
        std::fs::write(&path, serde_json::to_string_pretty(&serde_json::json!({"seed": seed, "targets": v}))?)?;
    }
    if total_panics > 0 {
        eprintln!("{total_panics} panicking inputs");
        std::process::exit(1);
    }
    Ok(())
}
