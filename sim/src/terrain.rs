//! Terrain: the curriculum grid, the evaluation terrains, and exact height queries.
//!
//! Ground is one parry heightfield built from a regular height grid (world x, y; z up): the
//! rapier backend's ground collider, and what the native engine's link queries meet (its sole
//! corners read the same triangles through [`Terrain::height_and_normal`]). Rapier's heightfield is Y-up with rows along its local z, so
//! the collider is turned +90° about x (local y → world z, local z → world −y) and the grid's
//! rows are flipped to match.
//!
//! [`Terrain::height_at`] interpolates the grid on the same two triangles per cell that parry
//! uses, so the height the policy's privileged heightmap reports is the height the feet touch.
//! Step edges lie on grid nodes: away from the one-cell ramp at each edge, stair heights are
//! exact.

use crate::config::{TerrainConfig, TerrainKind};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use rapier3d::math::{Pose, Real, Rotation, Vector};
use rapier3d::parry::shape::HeightFieldFlags;
use rapier3d::parry::utils::Array2;
use rapier3d::prelude::*;
use std::sync::Arc;

/// A height generator: world-grid (x, y) from node (0, 0), m, to height, m.
type HeightFn = Box<dyn Fn(Real, Real, &mut Pcg64) -> Real>;

/// Terrain types of the curriculum grid, one per column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TileType {
    Flat,
    SmoothSlope,
    RoughSlope,
    StairsUp,
    StairsDown,
    Discrete,
}

impl TileType {
    /// The columns of the grid, in order.
    pub const ALL: [TileType; 6] = [
        TileType::Flat,
        TileType::SmoothSlope,
        TileType::RoughSlope,
        TileType::StairsUp,
        TileType::StairsDown,
        TileType::Discrete,
    ];
}

/// Evaluation strip geometry (m, strip frame: the robot starts at x = START and walks +x).
pub mod eval {
    /// Strip length along x, m.
    pub const LENGTH_M: f32 = 16.0;
    /// Strip width along y, m.
    pub const WIDTH_M: f32 = 4.0;
    /// Start of the robot, m.
    pub const START_X_M: f32 = 2.0;
    /// Where the obstacle begins, m.
    pub const FEATURE_X_M: f32 = 5.0;
    /// A traversal succeeds when the base passes this x, m.
    pub const GOAL_X_M: f32 = 12.0;
    /// Stairs: steps, step height (m) and depth (m).
    pub const STAIR_STEPS: usize = 3;
    pub const STAIR_HEIGHT_M: f32 = 0.10;
    pub const STAIR_DEPTH_M: f32 = 0.30;
    /// Slope angle, rad (25°).
    pub const SLOPE_RAD: f32 = 25.0 * std::f32::consts::PI / 180.0;
    /// Bars: height and depth, m.
    pub const BAR_HEIGHT_M: f32 = 0.04;
    pub const BAR_DEPTH_M: f32 = 0.10;
    /// Soft ground: bump amplitude, m.
    pub const SOFT_BUMP_M: f32 = 0.02;
}

/// A grid cell's triangle under a query point ([`Terrain::facet`]).
#[derive(Debug, Clone, Copy)]
struct Facet {
    h00: Real,
    u: Real,
    v: Real,
    du: Real,
    dv: Real,
    rx: Real,
    ry: Real,
}

/// The ground of one environment.
#[derive(Debug, Clone)]
pub struct Terrain {
    pub kind: TerrainKind,
    /// World (x, y) of grid node (0, 0), m.
    pub origin_m: [Real; 2],
    pub resolution_m: Real,
    pub nx: usize,
    pub ny: usize,
    /// Heights, m, `iy * nx + ix`; empty for flat ground.
    heights: Arc<Vec<Real>>,
    shape: SharedShape,
    collider_pose: Pose,
    pub tile_size_m: Real,
    pub levels: usize,
    /// Contact natural frequency for soft ground, Hz (None: rapier's default).
    pub soft_contact_hz: Option<Real>,
}

impl Terrain {
    /// Builds the terrain `cfg.kind` describes.
    pub fn generate(cfg: &TerrainConfig) -> Self {
        let res = cfg.resolution_m;
        let mut rng = Pcg64::seed_from_u64(cfg.seed);
        let (width, depth, fill): (Real, Real, HeightFn) = match cfg.kind {
            TerrainKind::Flat => return Self::flat(cfg),
            TerrainKind::Curriculum => {
                let w = cfg.levels as Real * cfg.tile_size_m + 2.0 * cfg.border_m;
                let d = TileType::ALL.len() as Real * cfg.tile_size_m + 2.0 * cfg.border_m;
                let c = cfg.clone();
                (
                    w,
                    d,
                    Box::new(move |x, y, rng| curriculum_height(&c, x, y, rng)),
                )
            }
            kind => {
                let w = eval::LENGTH_M + 2.0 * cfg.border_m;
                let d = eval::WIDTH_M + 2.0 * cfg.border_m;
                let border = cfg.border_m;
                let bars = bar_positions(&mut rng);
                let phases: [Real; 6] =
                    std::array::from_fn(|_| rng.gen_range(0.0..std::f32::consts::TAU));
                (
                    w,
                    d,
                    Box::new(move |x, y, _| {
                        eval_height(kind, x - border, y - border, &bars, &phases)
                    }),
                )
            }
        };
        let nx = (width / res).round() as usize + 1;
        let ny = (depth / res).round() as usize + 1;
        let mut heights = vec![0.0; nx * ny];
        // Discrete obstacles are drawn per tile before sampling nodes; the closure handles the
        // rest node by node.
        for iy in 0..ny {
            for ix in 0..nx {
                heights[iy * nx + ix] = fill(ix as Real * res, iy as Real * res, &mut rng);
            }
        }
        if cfg.kind == TerrainKind::Curriculum {
            add_discrete_obstacles(cfg, &mut heights, nx, &mut rng);
        }
        let soft_contact_hz =
            (cfg.kind == TerrainKind::EvalSoft).then_some(cfg.soft_contact_natural_frequency_hz);
        Self::from_grid(cfg, [0.0, 0.0], nx, ny, heights, soft_contact_hz)
    }

    fn flat(cfg: &TerrainConfig) -> Self {
        Self {
            kind: TerrainKind::Flat,
            origin_m: [0.0, 0.0],
            resolution_m: cfg.resolution_m,
            nx: 0,
            ny: 0,
            heights: Arc::new(Vec::new()),
            shape: SharedShape::halfspace(Vector::Z),
            collider_pose: Pose::IDENTITY,
            tile_size_m: cfg.tile_size_m,
            levels: 1,
            soft_contact_hz: None,
        }
    }

    /// A terrain from an explicit grid (`heights[iy * nx + ix]`, node (0,0) at `origin_m`).
    pub fn from_grid(
        cfg: &TerrainConfig,
        origin_m: [Real; 2],
        nx: usize,
        ny: usize,
        heights: Vec<Real>,
        soft_contact_hz: Option<Real>,
    ) -> Self {
        let res = cfg.resolution_m;
        let (sx, sy) = ((nx - 1) as Real * res, (ny - 1) as Real * res);
        // Row i of the heightfield runs along local z = world −y: i = ny − 1 − iy.
        let grid = Array2::from_fn(ny, nx, |i, j| heights[(ny - 1 - i) * nx + j]);
        // Without FIX_INTERNAL_EDGES parry takes each triangle's own edge normals, and a foot
        // sliding across the shared edges of a flat grid meets bumps that a plane never has.
        let shape = SharedShape::heightfield_with_flags(
            grid,
            Vector::new(sx, 1.0, sy),
            HeightFieldFlags::FIX_INTERNAL_EDGES,
        );
        let collider_pose = Pose::from_parts(
            Vector::new(origin_m[0] + sx * 0.5, origin_m[1] + sy * 0.5, 0.0),
            Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2),
        );
        Self {
            kind: cfg.kind,
            origin_m,
            resolution_m: res,
            nx,
            ny,
            heights: Arc::new(heights),
            shape,
            collider_pose,
            tile_size_m: cfg.tile_size_m,
            levels: cfg.levels,
            soft_contact_hz,
        }
    }

    /// The grid facet under world (x, y): the height at its (0, 0) corner, the position (u, v)
    /// in the cell, the height's slopes along u and v on the triangle (x, y) is on (the same
    /// split as parry's), and (x, y) relative to the grid in cells. `None` on flat ground.
    fn facet(&self, x: Real, y: Real) -> Option<Facet> {
        if self.heights.is_empty() {
            return None;
        }
        let rx = (x - self.origin_m[0]) / self.resolution_m;
        let ry = (y - self.origin_m[1]) / self.resolution_m;
        let fx = rx.clamp(0.0, (self.nx - 1) as Real);
        let fy = ry.clamp(0.0, (self.ny - 1) as Real);
        let ix = (fx.floor() as usize).min(self.nx - 2);
        let iy = (fy.floor() as usize).min(self.ny - 2);
        let (u, v) = (fx - ix as Real, fy - iy as Real);
        let h = |dx: usize, dy: usize| self.heights[(iy + dy) * self.nx + ix + dx];
        let (h00, h10, h01, h11) = (h(0, 0), h(1, 0), h(0, 1), h(1, 1));
        // parry splits each cell along the diagonal (0,0)–(1,1) in these coordinates.
        let (du, dv) = if u <= v {
            (h11 - h01, h01 - h00)
        } else {
            (h10 - h00, h11 - h10)
        };
        Some(Facet {
            h00,
            u,
            v,
            du,
            dv,
            rx,
            ry,
        })
    }

    /// Ground height at world (x, y), m. Outside the grid: the nearest edge node's height.
    pub fn height_at(&self, x: Real, y: Real) -> Real {
        self.facet(x, y)
            .map_or(0.0, |f| f.h00 + f.u * f.du + f.v * f.dv)
    }

    /// Ground height at world (x, y), m, and the unit normal of the facet there: the same
    /// triangles as [`Terrain::height_at`] (flat outside the grid along the clamped axis).
    pub fn height_and_normal(&self, x: Real, y: Real) -> (Real, Vector) {
        let Some(f) = self.facet(x, y) else {
            return (0.0, Vector::Z);
        };
        // Outside the grid the height is held along the clamped axis: no slope there.
        let inside = |r: Real, n: usize| (0.0..=(n - 1) as Real).contains(&r);
        let gx = if inside(f.rx, self.nx) {
            f.du / self.resolution_m
        } else {
            0.0
        };
        let gy = if inside(f.ry, self.ny) {
            f.dv / self.resolution_m
        } else {
            0.0
        };
        (
            f.h00 + f.u * f.du + f.v * f.dv,
            Vector::new(-gx, -gy, 1.0).normalize(),
        )
    }

    /// The ground as a parry shape and its world pose (the rapier backend's collider, the
    /// native engine's link queries).
    pub fn ground_shape(&self) -> (&SharedShape, Pose) {
        (&self.shape, self.collider_pose)
    }

    /// Highest ground over the world box [x0, x1] × [y0, y1], m: the maximum over the grid
    /// nodes of every cell the box touches (heights are piecewise linear, so this bounds the
    /// true maximum from above).
    pub fn max_height_in(&self, x0: Real, x1: Real, y0: Real, y1: Real) -> Real {
        if self.heights.is_empty() {
            return 0.0;
        }
        let node = |v: Real, origin: Real, n: usize, round: fn(Real) -> Real| {
            round((v - origin) / self.resolution_m).clamp(0.0, (n - 1) as Real) as usize
        };
        let (i0, i1) = (
            node(x0, self.origin_m[0], self.nx, Real::floor),
            node(x1, self.origin_m[0], self.nx, Real::ceil),
        );
        let (j0, j1) = (
            node(y0, self.origin_m[1], self.ny, Real::floor),
            node(y1, self.origin_m[1], self.ny, Real::ceil),
        );
        let mut top = Real::MIN;
        for j in j0..=j1 {
            let row = &self.heights[j * self.nx..(j + 1) * self.nx];
            for &h in &row[i0..=i1] {
                top = top.max(h);
            }
        }
        top
    }

    /// Is (x, y) over the generated ground (always true on flat ground)?
    pub fn contains(&self, x: Real, y: Real) -> bool {
        if self.heights.is_empty() {
            return true;
        }
        let (sx, sy) = (
            (self.nx - 1) as Real * self.resolution_m,
            (self.ny - 1) as Real * self.resolution_m,
        );
        let (lx, ly) = (x - self.origin_m[0], y - self.origin_m[1]);
        lx >= 0.0 && ly >= 0.0 && lx <= sx && ly <= sy
    }

    /// Number of terrain-type columns (1 unless curriculum).
    pub fn types(&self) -> usize {
        if self.kind == TerrainKind::Curriculum {
            TileType::ALL.len()
        } else {
            1
        }
    }

    /// Where a robot of curriculum cell (level, type) starts, world (x, y), m, before the
    /// random offset; on evaluation strips the start line, on flat ground the origin.
    pub fn spawn_xy(&self, level: usize, ty: usize, border_m: Real) -> [Real; 2] {
        match self.kind {
            TerrainKind::Flat => [0.0, 0.0],
            TerrainKind::Curriculum => [
                border_m + (level as Real + 0.5) * self.tile_size_m,
                border_m + (ty as Real + 0.5) * self.tile_size_m,
            ],
            _ => [border_m + eval::START_X_M, border_m + eval::WIDTH_M * 0.5],
        }
    }
}

fn curriculum_height(cfg: &TerrainConfig, x: Real, y: Real, rng: &mut Pcg64) -> Real {
    let t = cfg.tile_size_m;
    let (lx, ly) = (x - cfg.border_m, y - cfg.border_m);
    if lx < 0.0 || ly < 0.0 {
        return 0.0;
    }
    let (level, ty) = ((lx / t) as usize, (ly / t) as usize);
    if level >= cfg.levels || ty >= TileType::ALL.len() {
        return 0.0;
    }
    let d = difficulty(level, cfg.levels);
    // Chebyshev distance from the tile centre beyond the platform: pyramids.
    let (u, v) = (lx - (level as Real + 0.5) * t, ly - (ty as Real + 0.5) * t);
    let r = (u.abs().max(v.abs()) - cfg.platform_size_m * 0.5).max(0.0);
    let slope = (d * cfg.max_slope_rad).tan();
    let step_h = 0.02 + d * (cfg.max_step_height_m - 0.02).max(0.0);
    let steps = (r / cfg.step_width_m - 1e-4).ceil().max(0.0);
    match TileType::ALL[ty] {
        TileType::Flat | TileType::Discrete => 0.0,
        TileType::SmoothSlope => slope * r,
        TileType::RoughSlope => {
            let amp = 0.01 + d * (cfg.max_roughness_m - 0.01).max(0.0);
            -slope * r + rng.gen_range(-amp..=amp)
        }
        TileType::StairsUp => step_h * steps,
        TileType::StairsDown => -step_h * steps,
    }
}

/// Difficulty in [0, 1] of a curriculum level.
pub fn difficulty(level: usize, levels: usize) -> Real {
    if levels <= 1 {
        0.0
    } else {
        level as Real / (levels - 1) as Real
    }
}

fn add_discrete_obstacles(cfg: &TerrainConfig, heights: &mut [Real], nx: usize, rng: &mut Pcg64) {
    let ty = TileType::ALL
        .iter()
        .position(|t| *t == TileType::Discrete)
        .unwrap_or(0);
    let res = cfg.resolution_m;
    let t = cfg.tile_size_m;
    const OBSTACLES_PER_TILE: usize = 30;
    for level in 0..cfg.levels {
        let d = difficulty(level, cfg.levels);
        let h_max = 0.03 + d * (cfg.max_obstacle_height_m - 0.03).max(0.0);
        let (x0, y0) = (
            cfg.border_m + level as Real * t,
            cfg.border_m + ty as Real * t,
        );
        for _ in 0..OBSTACLES_PER_TILE {
            let (w, l) = (rng.gen_range(0.4..1.0), rng.gen_range(0.4..1.0));
            let (cx, cy) = (rng.gen_range(0.0..t), rng.gen_range(0.0..t));
            let h = h_max * rng.gen_range(0.5..1.0) * if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            let (du, dv) = ((cx - t * 0.5).abs(), (cy - t * 0.5).abs());
            if du.max(dv) < cfg.platform_size_m * 0.5 + 0.5 {
                continue;
            }
            let ix0 = ((x0 + cx - w * 0.5) / res).round().max(0.0) as usize;
            let ix1 = ((x0 + (cx + w * 0.5).min(t)) / res).round() as usize;
            let iy0 = ((y0 + cy - l * 0.5) / res).round().max(0.0) as usize;
            let iy1 = ((y0 + (cy + l * 0.5).min(t)) / res).round() as usize;
            for iy in iy0..iy1 {
                for ix in ix0..ix1.min(nx) {
                    if let Some(cell) = heights.get_mut(iy * nx + ix) {
                        *cell = h;
                    }
                }
            }
        }
    }
}

fn bar_positions(rng: &mut Pcg64) -> Vec<Real> {
    let mut xs = Vec::new();
    let mut x = eval::FEATURE_X_M;
    while x < eval::GOAL_X_M - 1.0 {
        xs.push(x);
        x += rng.gen_range(0.4..1.0);
    }
    xs
}

/// Height of an evaluation strip at strip coordinates (x, y), m.
fn eval_height(kind: TerrainKind, x: Real, y: Real, bars: &[Real], phases: &[Real; 6]) -> Real {
    use eval::*;
    let f = x - FEATURE_X_M;
    match kind {
        TerrainKind::EvalStairs => {
            let run = STAIR_STEPS as Real * STAIR_DEPTH_M;
            let top = STAIR_STEPS as Real * STAIR_HEIGHT_M;
            const PLATFORM_M: Real = 2.0;
            let up = ((f / STAIR_DEPTH_M).floor() + 1.0).clamp(0.0, STAIR_STEPS as Real);
            if f < 0.0 {
                0.0
            } else if f < run + PLATFORM_M {
                (up * STAIR_HEIGHT_M).min(top)
            } else {
                let down = ((f - run - PLATFORM_M) / STAIR_DEPTH_M).floor() + 1.0;
                (top - down * STAIR_HEIGHT_M).max(0.0)
            }
        }
        TerrainKind::EvalSlope => {
            let rise = SLOPE_RAD.tan();
            const RAMP_M: Real = 1.5;
            const PLATFORM_M: Real = 2.0;
            let top = rise * RAMP_M;
            if f < 0.0 {
                0.0
            } else if f < RAMP_M {
                rise * f
            } else if f < RAMP_M + PLATFORM_M {
                top
            } else {
                (top - rise * (f - RAMP_M - PLATFORM_M)).max(0.0)
            }
        }
        TerrainKind::EvalBars => {
            if bars.iter().any(|&b| x >= b && x < b + BAR_DEPTH_M) {
                BAR_HEIGHT_M
            } else {
                0.0
            }
        }
        TerrainKind::EvalSoft => {
            if !(FEATURE_X_M - 1.0..GOAL_X_M + 2.0).contains(&x) {
                return 0.0;
            }
            let w = [1.7, 2.9, 4.3];
            let s: Real = (0..3)
                .map(|k| (w[k] * x + phases[k]).sin() * (w[k] * 0.8 * y + phases[k + 3]).cos())
                .sum();
            SOFT_BUMP_M * s / 3.0
        }
        TerrainKind::Flat | TerrainKind::Curriculum => 0.0,
    }
}

/// The terrain curriculum rule (docs/robot.md): walked farther than half a tile → one level up (past
/// the top → a random level); walked less than half the commanded distance → one level down.
pub fn next_level(
    level: usize,
    levels: usize,
    walked_m: Real,
    commanded_m: Real,
    tile_size_m: Real,
    rng: &mut impl Rng,
) -> usize {
    if walked_m > tile_size_m * 0.5 {
        if level + 1 >= levels {
            rng.gen_range(0..levels)
        } else {
            level + 1
        }
    } else if walked_m < commanded_m * 0.5 {
        level.saturating_sub(1)
    } else {
        level
    }
}
