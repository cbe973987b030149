//! Criterion benchmarks of the model algorithms on LWA-4P assembly I (built through the record
//! path with `characterization::load_assembly`). `cargo bench -p modrob-model --bench dynamics`.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use modrob_model::{self as model, Model, SynthesisOptions, Workspace};
use nalgebra::DMatrix;

fn bench(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/modules/schunk-lwa4p.toml");
    let records = modrob_records::characterization::load_assembly(&path, "I").unwrap();
    let m = Model::from_records(&records, &SynthesisOptions::default()).unwrap();
    let n = m.dof();
    let mut ws = Workspace::new(&m);
    let q: Vec<f64> = (0..n).map(|i| 0.3 * i as f64 - 0.7).collect();
    let dq: Vec<f64> = (0..n).map(|i| 0.5 - 0.1 * i as f64).collect();
    let dqr: Vec<f64> = (0..n).map(|i| 0.4 - 0.05 * i as f64).collect();
    let ddq: Vec<f64> = (0..n).map(|i| 1.0 - 0.2 * i as f64).collect();
    let mut tau = vec![0.0; n];
    let mut mm = DMatrix::zeros(n, n);
    c.bench_function("synthesis_lwa4p_I", |b| {
        b.iter(|| Model::from_records(black_box(&records), &SynthesisOptions::default()))
    });
    c.bench_function("rnea", |b| {
        b.iter(|| model::rnea(&m, &mut ws, black_box(&q), &dq, &ddq, &mut tau))
    });
    c.bench_function("rnea_modified", |b| {
        b.iter(|| model::rnea_modified(&m, &mut ws, black_box(&q), &dq, &dqr, &ddq, &mut tau))
    });
    c.bench_function("gravity", |b| {
        b.iter(|| model::gravity(&m, &mut ws, black_box(&q), &mut tau))
    });
    c.bench_function("mass_matrix_crba", |b| {
        b.iter(|| model::crba::mass_matrix_crba(&m, &mut ws, black_box(&q), &mut mm))
    });
    c.bench_function("mass_matrix_rnea_columns", |b| {
        b.iter(|| model::mass_matrix_rnea(&m, &mut ws, black_box(&q), &mut mm))
    });
    c.bench_function("forward_kinematics", |b| {
        b.iter(|| model::forward_kinematics(&m, &mut ws, black_box(&q)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
