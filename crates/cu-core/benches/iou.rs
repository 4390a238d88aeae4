//! Rotated IoU throughput: the specialised clipper vs parry3d, pairs per second.
//!
//! `cargo bench -p cu-core --bench iou`
#![allow(missing_docs)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use cu_core::Box3;
use cu_core::iou::{bev_intersection, bev_intersection_parry, iou_3d};
use rand::{Rng, SeedableRng};
use std::hint::black_box;

fn pairs(n: usize) -> Vec<(Box3, Box3)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    let pi = std::f64::consts::PI;
    (0..n)
        .map(|_| {
            let a = Box3::from_kitti(
                1.5,
                rng.random_range(1.4..1.9),
                rng.random_range(3.2..4.6),
                rng.random_range(-10.0..10.0),
                1.7,
                rng.random_range(5.0..50.0),
                rng.random_range(-pi..pi),
            );
            let b = Box3 {
                x: a.x + rng.random_range(-1.5..1.5),
                z: a.z + rng.random_range(-1.5..1.5),
                ry: a.ry + rng.random_range(-0.5..0.5),
                ..a
            };
            (a, b)
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let ps = pairs(4096);
    let mut g = c.benchmark_group("bev_intersection");
    g.throughput(Throughput::Elements(ps.len() as u64));
    g.bench_function("clipper", |bch| {
        bch.iter(|| {
            ps.iter()
                .map(|(a, b)| bev_intersection(black_box(a), black_box(b)))
                .sum::<f64>()
        })
    });
    g.bench_function("parry3d", |bch| {
        bch.iter(|| {
            ps.iter()
                .map(|(a, b)| bev_intersection_parry(black_box(a), black_box(b)))
                .sum::<f64>()
        })
    });
    g.bench_function("iou_3d", |bch| {
        bch.iter(|| {
            ps.iter()
                .map(|(a, b)| iou_3d(black_box(a), black_box(b)))
                .sum::<f64>()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
