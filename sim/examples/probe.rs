use fleet_sim::global_path::*;
use fleet_sim::maps::SimMap;
fn main() {
    let text = std::fs::read_to_string("../maps/mrpb/tasks.csv").unwrap();
    let mut cur = String::new();
    let mut map = None;
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f[0] != cur { cur = f[0].to_string(); map = Some(SimMap::builtin(&cur).unwrap()); }
        let m = map.as_ref().unwrap();
        let s = (f[2].parse::<f64>().unwrap(), f[3].parse::<f64>().unwrap());
        let g = (f[5].parse::<f64>().unwrap(), f[6].parse::<f64>().unwrap());
        let t = std::time::Instant::now();
        let mut a = PathPlanner::new(m.field(), 0.25, AStarConfig::default()).unwrap();
        let r = a.plan(s, g);
        println!("{} {} start clr {:.3} goal clr {:.3} -> {:?} in {:?}", f[0], f[1], m.clearance(s.0,s.1), m.clearance(g.0,g.1),
          r.as_ref().map(|p| (p.length(), p.points().len())).map_err(|e| e.to_string()), t.elapsed());
    }
}
