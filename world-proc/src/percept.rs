//! SPEC §1 "Percept": 8 sample points at `sample_distance` around the agent, k = 0
//! straight ahead and increasing to the agent's left by π/4; for each feature f (path,
//! wall, food) and point p_k,
//! `v[f·8 + k] = max over cells c of feature f with |p_k − centre(c)| ≤ cutoff of
//! exp(−(|p_k − centre(c)| / kernel_width)²)`, 0 if there is none. Off-map cells are wall.

use crate::world::WorldParams;
use affectrl_shared::messages::{Percept, PERCEPT_LEN};
use affectrl_shared::{Feature, Heading, Map, Pose};

/// Cells of padding around the map in the feature grid, so every cell a sample point
/// can see is inside the grid (points lie ≤ sample_distance + 1 cell off the map, and
/// the cutoff reaches 2 cells further).
const PAD: i32 = 4;

/// The map's features on a padded grid, for lookups without bounds checks.
#[derive(Debug, Clone)]
pub struct FeatureGrid {
    width: i32,
    height: i32,
    features: Vec<Feature>,
}

impl FeatureGrid {
    pub fn new(map: &Map) -> FeatureGrid {
        let width = map.width() as i32 + 2 * PAD;
        let height = map.height() as i32 + 2 * PAD;
        let mut features = Vec::with_capacity((width * height) as usize);
        for row in 0..height {
            for col in 0..width {
                let pos = affectrl_shared::CellPos {
                    col: col - PAD,
                    row: row - PAD,
                };
                features.push(map.cell(pos).feature());
            }
        }
        FeatureGrid {
            width,
            height,
            features,
        }
    }

    /// Feature of map cell (col, row); anything off the padded grid is wall.
    #[inline]
    pub fn feature(&self, col: i32, row: i32) -> Feature {
        let (c, r) = (col + PAD, row + PAD);
        if c < 0 || r < 0 || c >= self.width || r >= self.height {
            Feature::Wall
        } else {
            self.features[(r * self.width + c) as usize]
        }
    }
}

/// The 24-value percept at `pose`.
pub fn percept(grid: &FeatureGrid, params: &WorldParams, pose: Pose) -> Percept {
    let mut v = [0.0f32; PERCEPT_LEN];
    let cs = params.cell_size;
    let cutoff2 = params.kernel_cutoff * params.kernel_cutoff;
    // How many cells away a visible centre can be.
    let reach = (params.kernel_cutoff / cs).ceil() as i32;
    for k in 0..8u8 {
        // θ + kπ/4 is heading index h + 2k.
        let (ux, uy) = Heading::unit_of(pose.heading.index().wrapping_add(2 * k));
        let px = pose.x + params.sample_distance * ux;
        let py = pose.y + params.sample_distance * uy;
        let pc = (px / cs).floor() as i32;
        let pr = (py / cs).floor() as i32;
        // Smallest squared distance to a centre of each feature within the cutoff.
        let mut best = [f32::INFINITY; 3];
        for row in pr - reach..=pr + reach {
            let dy = py - (cs * row as f32 + cs / 2.0);
            for col in pc - reach..=pc + reach {
                let dx = px - (cs * col as f32 + cs / 2.0);
                let d2 = dx * dx + dy * dy;
                if d2 <= cutoff2 {
                    let f = grid.feature(col, row) as usize;
                    if d2 < best[f] {
                        best[f] = d2;
                    }
                }
            }
        }
        for (f, &d2) in best.iter().enumerate() {
            if d2.is_finite() {
                let t = d2.sqrt() / params.kernel_width;
                v[f * 8 + usize::from(k)] = (-(t * t)).exp();
            }
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::{Config, Map};

    fn setup() -> (FeatureGrid, WorldParams) {
        let c = Config::chapter_literal();
        (
            FeatureGrid::new(&Map::default_map()),
            WorldParams::from_config(&c.world),
        )
    }

    fn at(x: f32, y: f32, h: u8) -> Pose {
        Pose {
            x,
            y,
            heading: Heading::new(h).unwrap(),
        }
    }

    const PATH: usize = 0;
    const WALL: usize = 8;
    const FOOD: usize = 16;

    #[test]
    fn wall_straight_ahead_at_20_reads_one() {
        let (g, p) = setup();
        // Start cell S (10,3), facing east: the point ahead is the centre of wall (11,3).
        let v = percept(&g, &p, at(210.0, 70.0, 0));
        assert_eq!(v[WALL], 1.0);
        // Facing west the point ahead is the centre of path (9,3).
        let v = percept(&g, &p, at(210.0, 70.0, 8));
        assert_eq!(v[PATH], 1.0);
    }

    #[test]
    fn ten_units_off_a_centre_reads_one_over_e() {
        let (g, p) = setup();
        // At (205, 70) facing east the point ahead is (225, 70): 5 units into wall (11,3)
        // from its centre at (230,70) and 15 from path (10,3)'s centre... use 10 units off.
        let v = percept(&g, &p, at(200.0, 70.0, 0));
        // Point ahead (220, 70) lies on the border between path (10,3) and wall (11,3):
        // 10 units from both centres.
        let e_inv = (-1.0f32).exp();
        assert!((v[WALL] - e_inv).abs() < 1e-6, "{}", v[WALL]);
        assert!((v[PATH] - e_inv).abs() < 1e-6, "{}", v[PATH]);
    }

    #[test]
    fn junction_centres_read_hand_computed_values() {
        let (g, p) = setup();
        // Junction 1 = E at (4,3), centre (90, 70), facing west (8).
        let v = percept(&g, &p, at(90.0, 70.0, 8));
        // k=0 ahead → (70,70) = wall (3,3) centre.
        assert_eq!(v[WALL], 1.0);
        // k=2 (left of west = south) → (90,90) = path (4,4) centre.
        assert_eq!(v[PATH + 2], 1.0);
        // k=4 behind (east) → (110,70) = path (5,3).
        assert_eq!(v[PATH + 4], 1.0);
        // k=6 right (north) → (90,50) = path (4,2).
        assert_eq!(v[PATH + 6], 1.0);
        // k=1 ahead-left (south-west) → (90−14.142, 70+14.142): nearest wall centre (3,4)
        // at (70,90) is 5.858·√2 = 8.284 away → exp(−0.6863).
        let d = ((90.0f32 - 20.0 * std::f32::consts::FRAC_1_SQRT_2 - 70.0).powi(2)
            + (70.0f32 + 20.0 * std::f32::consts::FRAC_1_SQRT_2 - 90.0).powi(2))
        .sqrt();
        assert!((v[WALL + 1] - (-(d / 10.0).powi(2)).exp()).abs() < 1e-6);
        // No food within 40 units of any point.
        assert!(v[FOOD..].iter().all(|&x| x == 0.0));
    }

    #[test]
    fn food_is_seen_from_junction_two() {
        let (g, p) = setup();
        // Junction 2 at (4,7), centre (90,150), facing west: the point ahead (70,150) is
        // path (3,7); food (2,7) centre (50,150) is 20 away → exp(−4).
        let v = percept(&g, &p, at(90.0, 150.0, 8));
        assert_eq!(v[PATH], 1.0);
        assert!((v[FOOD] - (-4.0f32).exp()).abs() < 1e-7);
    }

    #[test]
    fn off_map_reads_as_wall() {
        let c = Config::from_toml("[world]\nmap = \"SF\\n\"\n", "t").unwrap();
        let map = c.map().unwrap();
        let (g, p) = (FeatureGrid::new(&map), WorldParams::from_config(&c.world));
        // Facing north from S (10,10): the point ahead (10,−10) is the centre of an
        // off-map cell.
        let v = percept(&g, &p, at(10.0, 10.0, 4));
        assert_eq!(v[WALL], 1.0);
        // The start cell's own centre is 20 units behind the point.
        assert!((v[PATH] - (-4.0f32).exp()).abs() < 1e-7);
    }

    #[test]
    fn all_values_lie_in_unit_interval() {
        let (g, p) = setup();
        for h in 0..16 {
            for &(x, y) in &[(210.0, 70.0), (93.3, 111.1), (150.0, 70.0), (45.5, 150.0)] {
                let v = percept(&g, &p, at(x, y, h));
                assert!(v.iter().all(|&x| (0.0..=1.0).contains(&x)));
            }
        }
    }
}
