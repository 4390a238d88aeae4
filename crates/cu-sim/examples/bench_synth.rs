//! Frames per second of full 360-degree HDL-64E scans (scene, ray casting, labels; no
//! file writing), on a rayon pool of `--threads N` (default 2) threads.
//!
//!     cargo run --release -p cu-sim --example bench_synth -- [FRAMES] [--threads N] [--write DIR]
//!
//! With `--write DIR` it times `cu_sim::synthesize` instead (files written, DIR must be
//! new or empty).

use cu_sim::{SynthConfig, generate_frame};
use rayon::prelude::*;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut frames = 40usize;
    let mut threads = 2usize;
    let mut write = None;
    let mut i = 0;
    while i < args.len() {
        if args[i] == "--write" {
            write = Some(args.get(i + 1).ok_or("--write needs a directory")?.clone());
            i += 2;
        } else if args[i] == "--threads" {
            threads = args.get(i + 1).ok_or("--threads needs a value")?.parse()?;
            i += 2;
        } else {
            frames = args[i].parse()?;
            i += 1;
        }
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    if let Some(dir) = write {
        let mut cfg = SynthConfig::new(dir);
        cfg.frames = frames;
        let t = Instant::now();
        let r = pool.install(|| cu_sim::synthesize(&cfg, &|_, _| {}))?;
        let dt = t.elapsed().as_secs_f64();
        println!(
            "synthesize: {} frames written with {threads} threads in {dt:.2} s: {:.2} frames/s, \
             {:.0} points/scan, objects {:?}",
            r.frames,
            r.frames as f64 / dt,
            r.points as f64 / r.frames as f64,
            r.objects
        );
        return Ok(());
    }
    let cfg = SynthConfig::new("unused");
    // Warm-up frame.
    pool.install(|| generate_frame(&cfg, 1_000_000))?;
    let t = Instant::now();
    let stats: Vec<(usize, usize, usize)> = pool.install(|| {
        (0..frames)
            .into_par_iter()
            .map(|i| {
                generate_frame(&cfg, i)
                    .map(|f| (f.scan.points.len(), f.scene.mesh.len(), f.objects.len()))
            })
            .collect::<Result<_, _>>()
    })?;
    let dt = t.elapsed().as_secs_f64();
    let n = frames as f64;
    let pts: usize = stats.iter().map(|s| s.0).sum();
    let tris: usize = stats.iter().map(|s| s.1).sum();
    let objs: usize = stats.iter().map(|s| s.2).sum();
    println!(
        "{frames} frames, {threads} threads, {} rays/scan: {:.2} frames/s ({:.1} ms/frame), \
         {:.0} points/scan, {:.0} triangles/scene, {:.1} label lines/frame",
        cfg.sensor.rays(),
        n / dt,
        1000.0 * dt / n,
        pts as f64 / n,
        tris as f64 / n,
        objs as f64 / n
    );
    Ok(())
}
