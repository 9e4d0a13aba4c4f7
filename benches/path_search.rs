//! Benchmark `path_search`: time per search (field descent only, no path following)
//! of each method on the two study environments, so the cost of a second-order step
//! can be compared with gradient descent (e.g. LM vs GD time per solve).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use pursuit::plan::potential::{self, search, Method};
use pursuit::study::path_search::{scene_for, ENVIRONMENTS};

fn path_search(c: &mut Criterion) {
    let mut group = c.benchmark_group("path_search");
    for (env, text) in ENVIRONMENTS {
        for method in Method::ALL {
            let scene = scene_for(text, method).expect("study scenario");
            let params = potential::Params::from_scene(&scene).expect("study options");
            let field = potential::goal_field(&scene, &params.field).expect("goal scene");
            let start = scene.pursuer.position();
            group.bench_function(format!("{env}/{}", method.as_str()), |b| {
                b.iter(|| {
                    search(
                        black_box(&field),
                        black_box(start),
                        scene.capture_radius,
                        &params.search,
                    )
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, path_search);
criterion_main!(benches);
