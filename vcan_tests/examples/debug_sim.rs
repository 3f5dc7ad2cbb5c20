use clampd::config::Config;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim::Simulation;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut cfg = Config::load(std::path::Path::new(&args[1])).unwrap();
    cfg.urdf = "config/robot/dual_arm.urdf".into();
    let s = Scenario::from_file(&args[2]).unwrap();
    let from: f64 = args[3].parse().unwrap();
    let to: f64 = args[4].parse().unwrap();
    let every: usize = args.get(5).map(|x| x.parse().unwrap()).unwrap_or(1);
    let mut sim = Simulation::new(&cfg, &s).unwrap();
    sim.step_debug(from, to, every);
}
