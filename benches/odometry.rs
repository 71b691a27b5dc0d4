//! LiDAR odometry (`lcec::odometry`) over a synthetic drive at 10 m/s: the
//! cost of registering one 0.1 s window; of following a weaving rig window
//! by window (`lcec::follow`: each deskewed and registered twice), which
//! `lcecd` pays for every pair; of registering a window after a gap from
//! the one prediction or from the turns the follower sweeps; and of
//! measuring a timed capture's own velocity (`lcec::capture_velocity`),
//! which `lcec calibrate --velocity odometry` pays once a cloud.
use criterion::{criterion_group, criterion_main, Criterion};
use lcec::capture_velocity::{measured_velocity, CaptureVelocityParams};
use lcec::cloud::PointCloud;
use lcec::follow::RigFollower;
use lcec::odometry::{LidarOdometry, OdometryParams};
use lcec::sim::lidar::{scan, scan_driving, timed_window, weaving_shuttle, LidarNoise};
use lcec::sim::scene::Scene;
use lcec::sim::LidarModel;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};

fn registration(c: &mut Criterion) {
    // Twelve windows 1 m apart on a road cleared along them, as the odometry's own drive test takes them.
    let scene = Scene::generate(3).with_road_driven(0.0, 11.0);
    for lidar in [LidarModel::Mid70, LidarModel::Mid360, LidarModel::Spin64] {
        let windows: Vec<_> = (0..12)
            .map(|k| scan(&scene.driven(k as f64), lidar, k as f64 * 0.1, 0.1, &LidarNoise::default(), 3))
            .collect();
        // `lcecd`'s voxels, and the coarser ones it used until stop 40.
        for voxel_m in [OdometryParams::default().voxel_m, 1.0] {
            let params = OdometryParams { voxel_m, ..OdometryParams::default() };
            c.bench_function(&format!("odometry, {lidar}, 12 windows of 0.1 s, {voxel_m} m voxels"), |b| {
                b.iter(|| {
                    let mut odometry = LidarOdometry::new(params);
                    windows.iter().map(|w| odometry.register(w).is_ok()).filter(|&ok| ok).count()
                })
            });
        }
    }
}

/// The 3 m shuttle weaving 0.1 m (turning at up to 49°/s) that `lcecd`'s
/// driving test replays: the rig's pose at a time.
fn weave() -> impl Fn(f64) -> Isometry3<f64> {
    weaving_shuttle(3.0, 0.1, 4.8)
}

/// The k-th 0.1 s pair of [`weave`], its times from its centre.
fn weave_pair(scene: &Scene, k: usize) -> (PointCloud, u64) {
    timed_window(scene, LidarModel::Mid70, 0.1 * k as f64, 0.1, &LidarNoise::default(), 3, weave())
}

fn following(c: &mut Criterion) {
    // Twelve pairs of the weave from 0.5 s in.
    let scene = Scene::generate(3);
    let pairs: Vec<_> = (5..17).map(|k| weave_pair(&scene, k)).collect();
    c.bench_function("follower, mid70, 12 pairs of a weaving drive", |b| {
        b.iter(|| {
            let mut follower = RigFollower::new(OdometryParams::default());
            let mut registered = 0;
            for (cloud, centre_ns) in &pairs {
                registered += usize::from(follower.follow(&mut cloud.clone(), *centre_ns, 0.0).is_some());
            }
            registered
        })
    });
}

fn gap_sweep(c: &mut Criterion) {
    // What a gap's turn sweep adds to a registration (`lcec::follow`): the
    // weave's pair 10 registered after pairs 0-7 (8 and 9 dropped), from the
    // one prediction or from 31 turns of it, which the odometry fits first.
    let scene = Scene::generate(3);
    let mut before = LidarOdometry::new(OdometryParams::default());
    (0..8).for_each(|k| _ = before.register(&weave_pair(&scene, k).0));
    let after_the_gap = weave_pair(&scene, 10).0;
    let rig = weave();
    let one = [rig(0.75).inverse() * rig(1.05)];
    let turned: Vec<Isometry3<f64>> = (-15..=15)
        .map(|k| one[0] * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), f64::from(k) * 1.5_f64.to_radians()))
        .collect();
    for (what, predicted) in [("1 prediction", &one[..]), ("31 turns", &turned[..])] {
        c.bench_function(&format!("odometry, mid70, a window after a gap, from {what}"), |b| {
            b.iter(|| before.clone().register_refined(&after_the_gap, predicted, |_| None).is_ok())
        });
    }
}

fn capture_velocity(c: &mut Criterion) {
    let scene = Scene::generate(3).with_road_driven(0.0, 10.0);
    let capture = scan_driving(&scene, LidarModel::Mid70, 0.0, 1.0, &LidarNoise::default(), 3, 10.0);
    c.bench_function("capture velocity, mid70, 1 s at 10 m/s", |b| {
        b.iter(|| measured_velocity(&capture, &CaptureVelocityParams::default()).is_ok())
    });
}

criterion_group!(benches, registration, following, gap_sweep, capture_velocity);
criterion_main!(benches);
