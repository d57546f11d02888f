//! CPM encode and decode with 2 sensors and 30 objects (TS 103 324 V2.1.1 UPER).
//! `cargo bench --bench cpm_codec`; figures in bench/RESULTS.md.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use v2x::cpm::{self, Cpm, CpmEncoding, ObjectClassKind, PerceivedObjectReport, SensorDescription};
use v2x::{GeoPosition, TimestampIts};

fn cpm_30() -> Cpm {
    Cpm {
        station_id: 1001,
        reference_time: TimestampIts::from_unix_ms(1_797_210_000_123),
        reference_position: GeoPosition::new(52.2671, 10.521),
        sensors: (1..=2)
            .map(|id| SensorDescription {
                sensor_id: id,
                sensor_type: cpm::SENSOR_TYPE_MONOVIDEO,
                range_m: 90.0,
                opening_start_deg: 340.0,
                opening_end_deg: 25.0,
                confidence_pct: 90,
            })
            .collect(),
        objects: (0..30)
            .map(|i| PerceivedObjectReport {
                object_id: 100 + i,
                measurement_delta_ms: -(i as i32 * 9),
                x_m: 5.0 + 3.0 * i as f64,
                y_m: 0.2,
                position_confidence_m: 1.5,
                velocity_mps: Some((-12.0, 0.1)),
                velocity_confidence_mps: 1.0,
                velocity_direction_confidence_deg: 5.0,
                age_ms: 1200,
                class: ObjectClassKind::PASSENGER_CAR,
                class_confidence_pct: 80,
                sensor_ids: vec![1],
                dimensions: Some(v2x::cpm::ObjectDimensions {
                    length_m: 4.5,
                    width_m: 1.8,
                    length_confidence_m: 0.8,
                    width_confidence_m: 0.2,
                }),
                heading_deg: None,
            })
            .collect(),
        total_objects: 30,
        segment: None,
        originating_rsu: true,
    }
}

fn bench(c: &mut Criterion) {
    let m = cpm_30();
    let bytes = cpm::encode_cpm(&m, CpmEncoding::Conformant).unwrap();
    eprintln!("CPM with 2 sensors and 30 objects: {} bytes", bytes.len());
    c.bench_function("cpm_encode_2_sensors_30_objects", |b| {
        b.iter(|| cpm::encode_cpm(black_box(&m), CpmEncoding::Conformant).unwrap())
    });
    c.bench_function("cpm_decode_2_sensors_30_objects", |b| b.iter(|| cpm::decode_cpm(black_box(&bytes)).unwrap()));
    c.bench_function("cpm_encode_segmented_1100_bytes", |b| {
        b.iter(|| cpm::encode_cpm_segmented(black_box(&m), 1100, CpmEncoding::Conformant).unwrap())
    });

    // GN framing on receive, and TS 103 097 signing/verification of the same CPM.
    use v2x::framing::{frame_into, unframe, Framing, GnSource, MessageKind};
    use v2x::security::{parse, Certificate, SigningIdentity, Verifier, PSID_CPM};
    let src = GnSource::new(1001, 15, m.reference_position);
    let mut gn = Vec::new();
    frame_into(&mut gn, Framing::Gn, MessageKind::Cpm, &bytes, &src, m.reference_time).unwrap();
    c.bench_function("gn_unframe_cpm", |b| b.iter(|| unframe(black_box(&gn)).unwrap().message.len()));
    let dir = std::env::temp_dir().join(format!("bench-pki-{}", std::process::id()));
    v2x::security::init_test_pki(&dir, v2x::TimestampIts(m.reference_time.0 - 3_600_000), 30, None).unwrap();
    let mut pole = SigningIdentity::load(&dir.join("pole.cert"), &dir.join("pole.key")).unwrap();
    let verifier = Verifier::from_certificates(
        ["root.cert", "aa.cert"].map(|f| Certificate::load(&dir.join(f)).unwrap()).to_vec(),
    );
    let _ = std::fs::remove_dir_all(&dir);
    let mut signed = Vec::with_capacity(2048);
    let mut t = m.reference_time;
    c.bench_function("ts103097_sign_cpm", |b| {
        b.iter(|| {
            signed.clear();
            t.0 += 200; // digest signer, as 4 of 5 CPMs a second are
            pole.sign_into(&mut signed, black_box(&gn[4..]), PSID_CPM, t, None);
        })
    });
    let mut first = Vec::new();
    pole.request_full_certificate();
    pole.sign_into(&mut first, &gn[4..], PSID_CPM, m.reference_time, None);
    verifier.verify(&parse(&first).unwrap().unwrap(), PSID_CPM, None).unwrap(); // learns the ticket
    signed.clear();
    pole.sign_into(&mut signed, &gn[4..], PSID_CPM, v2x::TimestampIts(m.reference_time.0 + 200), None);
    c.bench_function("ts103097_verify_cpm", |b| {
        b.iter(|| verifier.verify(&parse(black_box(&signed)).unwrap().unwrap(), PSID_CPM, None).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
