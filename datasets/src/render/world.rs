//! The scene the renderer's rays meet, in the world frame of the board (z = 0 its face, +z
//! into it): the printed board on its plate, the table around it (in the board's plane, or
//! `Surroundings::table_depth_mm` behind it), and balls (an occluder on a stand, the reference
//! sphere where it stands in view). And where the laser's light falls: the sheet's profile,
//! its ghost, and the shadows the plate and the balls cast from the projector.

use nalgebra::{Matrix3, Vector2, Vector3};
use robocal_core::geometry::Iso3;
use robocal_core::session::Polarity;

use crate::preset::Cell;

/// The printed sheet extends this many pitches beyond the outer circle centres.
pub const BOARD_MARGIN_PITCHES: f64 = 1.5;

/// The printed board and the table around it, in world coordinates on z = 0. What a sample
/// asks of the target (its extent, the albedos, each circle's radius) is worked out once: an
/// edge pixel takes 256 samples.
pub(super) struct Print {
    pitch_mm: f64,
    margin_mm: f64,
    /// The last column and row, as the nearest centre is clamped to them; times the pitch,
    /// the outer circle centres' extent.
    last: (f64, f64),
    ink: f64,
    paper: f64,
    table: f64,
    /// Radius of the circle in cell (row, col), mm, at `row · cols + col`.
    radius_mm: Vec<f64>,
    cols: usize,
}

impl Print {
    pub(super) fn new(cell: &Cell) -> Self {
        let t = &cell.target;
        let look = &cell.look;
        let (ink, paper) = match t.polarity {
            Polarity::DarkOnLight => (look.dark_albedo, look.light_albedo),
            Polarity::LightOnDark => (look.light_albedo, look.dark_albedo),
        };
        let radius_mm = (0..t.rows)
            .flat_map(|r| (0..t.cols).map(move |c| (r, c)))
            .map(|(r, c)| t.circle_diameter_mm(r, c) / 2.0)
            .collect();
        Self {
            pitch_mm: t.pitch_mm,
            margin_mm: BOARD_MARGIN_PITCHES * t.pitch_mm,
            last: (f64::from(t.cols - 1), f64::from(t.rows - 1)),
            ink,
            paper,
            table: look.table_albedo,
            radius_mm,
            cols: t.cols as usize,
        }
    }

    /// The signed distance (mm) of (x, y) on z = 0 from the plate's outline: ≥ 0 on the plate
    /// (the printed sheet).
    pub(super) fn border(&self, x: f64, y: f64) -> f64 {
        let (w, h) = (self.last.0 * self.pitch_mm, self.last.1 * self.pitch_mm);
        let m = self.margin_mm;
        (x + m).min(w + m - x).min(y + m).min(h + m - y)
    }

    /// Whether (x, y) on z = 0 lies on the board's plate.
    pub(super) fn on_plate(&self, x: f64, y: f64) -> bool {
        self.border(x, y) >= 0.0
    }

    /// The table's albedo.
    pub(super) fn table(&self) -> f64 {
        self.table
    }

    /// Albedo at (x, y) on z = 0, and the distance (mm) to the nearest albedo edge.
    pub(super) fn albedo(&self, x: f64, y: f64) -> (f64, f64) {
        let (w, h) = (self.last.0 * self.pitch_mm, self.last.1 * self.pitch_mm);
        let m = self.margin_mm;
        let border = (x + m).min(w + m - x).min(y + m).min(h + m - y);
        if border < 0.0 {
            return (self.table, -border);
        }
        let c = round(x / self.pitch_mm).clamp(0.0, self.last.0);
        let r = round(y / self.pitch_mm).clamp(0.0, self.last.1);
        let radius = self.radius_mm[r as usize * self.cols + c as usize];
        let d = ((x - c * self.pitch_mm).powi(2) + (y - r * self.pitch_mm).powi(2)).sqrt();
        let edge = (d - radius).abs().min(border);
        (if d < radius { self.ink } else { self.paper }, edge)
    }
}

/// `x.round()` (half away from zero) for |x| < 2⁵², without the call to `round` that the
/// baseline x86-64 target makes of it: the conversions truncate exactly there, and `x − t` is
/// exact. Beyond that range (never on the board), and for NaN, it is `x.round()` itself.
pub(super) fn round(x: f64) -> f64 {
    if x.abs() >= 4_503_599_627_370_496.0 || x.is_nan() {
        return x.round();
    }
    // The sign copied so that a zero is −0 below 0, as `round` gives it.
    let t = (x as i64 as f64).copysign(x);
    if (x - t).abs() >= 0.5 {
        t + x.signum()
    } else {
        t
    }
}

/// The board plane seen from a pose: ray → world point on z = 0, and the pixel's footprint.
pub(super) struct BoardView<'a> {
    pub(super) cell: &'a Cell,
    /// The camera's rotation in the world frame and the world's in the camera frame, as
    /// matrices (every sample's ray and point is turned by them), and the pose's translation.
    rot_world_cam: Matrix3<f64>,
    rot_cam_world: Matrix3<f64>,
    t_cam_world_mm: Vector3<f64>,
    pub(super) centre_w: Vector3<f64>,
    pub(super) print: Print,
}

impl<'a> BoardView<'a> {
    pub(super) fn new(cell: &'a Cell, pose_cam_world: &Iso3) -> Self {
        let centre_w = pose_cam_world.inverse().translation.vector;
        Self {
            cell,
            rot_world_cam: pose_cam_world
                .rotation
                .inverse()
                .to_rotation_matrix()
                .into_inner(),
            rot_cam_world: pose_cam_world.rotation.to_rotation_matrix().into_inner(),
            t_cam_world_mm: pose_cam_world.translation.vector,
            centre_w,
            print: Print::new(cell),
        }
    }

    /// World point hit by the normalised ray `n`, its distance along the ray, and the cosine
    /// of the viewing angle; `None` if the ray misses the plane.
    pub(super) fn hit(&self, n: Vector2<f64>) -> Option<(Vector3<f64>, f64, f64)> {
        let dir_w = self.rot_world_cam * Vector3::new(n.x, n.y, 1.0);
        if dir_w.z <= 1e-9 {
            return None;
        }
        let s = -self.centre_w.z / dir_w.z;
        let p = self.centre_w + dir_w * s;
        let len = dir_w.norm();
        Some((p, s * len, dir_w.z / len))
    }

    /// Where the normalised ray `n` meets the plane z = `depth_mm` (the table behind the
    /// board), its distance along the ray and the cosine of the viewing angle.
    pub(super) fn hit_at(
        &self,
        n: Vector2<f64>,
        depth_mm: f64,
    ) -> Option<(Vector3<f64>, f64, f64)> {
        let dir_w = self.rot_world_cam * Vector3::new(n.x, n.y, 1.0);
        if dir_w.z <= 1e-9 {
            return None;
        }
        let s = (depth_mm - self.centre_w.z) / dir_w.z;
        if s <= 0.0 {
            return None;
        }
        let p = self.centre_w + dir_w * s;
        let len = dir_w.norm();
        Some((p, s * len, dir_w.z / len))
    }

    /// A world point in the camera frame.
    pub(super) fn to_camera(&self, p_w: &Vector3<f64>) -> Vector3<f64> {
        self.rot_cam_world * p_w + self.t_cam_world_mm
    }

    /// A camera-frame point in the world frame.
    pub(super) fn to_world(&self, p_c: &Vector3<f64>) -> Vector3<f64> {
        self.rot_world_cam * (p_c - self.t_cam_world_mm)
    }

    /// Footprint of one pixel on the plane, mm (generous: it is used to find edge pixels).
    pub(super) fn footprint(&self, range_mm: f64, cos_view: f64) -> f64 {
        let k = &self.cell.camera.intrinsics;
        // One pixel's reach, ≥ the half-diagonal (0.71 px) for any in-image distortion.
        range_mm / (k.fu.min(k.fv) * cos_view.max(0.2))
    }
}

/// Signed distance (mm) of a camera-frame point from the laser plane.
pub(super) fn plane_distance(cell: &Cell, p_c: &Vector3<f64>) -> f64 {
    cell.laser_plane.normal.dot(p_c) + cell.laser_plane.d_mm
}

/// Where the laser projector sits: on the laser plane, on the camera's x axis (or y axis when
/// the plane is nearly parallel to x), i.e. at the sensor's baseline.
pub fn projector_position(cell: &Cell) -> Vector3<f64> {
    let n = cell.laser_plane.normal;
    let d = cell.laser_plane.d_mm;
    if n.x.abs() >= n.y.abs() {
        Vector3::new(-d / n.x, 0.0, 0.0)
    } else {
        Vector3::new(0.0, -d / n.y, 0.0)
    }
}

/// Laser sheet intensity (before albedo) at a lit surface point: Gaussian across the sheet,
/// times the cosine of incidence.
pub(super) fn sheet(
    cell: &Cell,
    p_c: &Vector3<f64>,
    normal_c: &Vector3<f64>,
    projector: &Vector3<f64>,
) -> f64 {
    let delta = plane_distance(cell, p_c);
    let sigma = cell.look.sheet_sigma_mm;
    if delta.abs() > 8.0 * sigma {
        return 0.0;
    }
    let to_proj = (projector - p_c).normalize();
    let cos_inc = normal_c.dot(&to_proj).max(0.0);
    cell.look.laser_level * cos_inc * (-0.5 * (delta / sigma).powi(2)).exp()
}

/// First intersection parameter of the ray `o + t·dir` (t > 0) with a sphere.
pub(super) fn ray_sphere(
    o: &Vector3<f64>,
    dir: &Vector3<f64>,
    centre: &Vector3<f64>,
    r: f64,
) -> Option<f64> {
    let oc = o - centre;
    let a = dir.norm_squared();
    let b = oc.dot(dir);
    let c = oc.norm_squared() - r * r;
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    let t1 = (-b - sq) / a;
    let t2 = (-b + sq) / a;
    if t1 > 1e-9 {
        Some(t1)
    } else if t2 > 1e-9 {
        Some(t2)
    } else {
        None
    }
}

/// Which surface a ray met.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum On {
    /// The board's plate (the printed sheet).
    Plate,
    /// The table around it.
    Table,
    /// A ball (the occluder, or the reference sphere in view).
    Ball,
}

/// What a ray met: the point (world and camera frame), the surface's outward normal (camera
/// frame), its albedo, the distance along the ray and the cosine of the viewing angle; and, for
/// sampling, how far the ray is from the nearest albedo edge of the board (mm), from the plate's
/// outline (mm, where the ray passed the board's plane) and from a ball's silhouette.
#[derive(Debug, Clone, Copy)]
pub(super) struct Hit {
    pub(super) p_w: Vector3<f64>,
    pub(super) p_c: Vector3<f64>,
    pub(super) normal_c: Vector3<f64>,
    pub(super) albedo: f64,
    pub(super) range_mm: f64,
    pub(super) cos_view: f64,
    pub(super) on: On,
    pub(super) edge_mm: f64,
    pub(super) outline_mm: f64,
    pub(super) silhouette_mm: f64,
}

impl Hit {
    /// The nearest edge of any kind (mm).
    pub(super) fn any_edge_mm(&self) -> f64 {
        self.edge_mm.min(self.outline_mm).min(self.silhouette_mm)
    }
}

/// The scene seen from one pose.
pub(super) struct World<'a> {
    pub(super) view: BoardView<'a>,
    depth_mm: f64,
    /// Balls in the camera frame: centre, radius, albedo.
    balls: Vec<(Vector3<f64>, f64, f64)>,
    /// The projector, camera frame and world frame.
    projector_c: Vector3<f64>,
    projector_w: Vector3<f64>,
    /// The board's face, in the camera frame, toward the camera.
    board_normal_c: Vector3<f64>,
}

impl<'a> World<'a> {
    /// The scene of `cell` from `pose_cam_world`, with the balls in `balls_world` (centre,
    /// radius, albedo) and the occluder, if the cell has one.
    pub(super) fn new(
        cell: &'a Cell,
        pose_cam_world: &Iso3,
        balls_world: &[(Vector3<f64>, f64, f64)],
    ) -> Self {
        let view = BoardView::new(cell, pose_cam_world);
        let s = &cell.surroundings;
        let mut balls: Vec<(Vector3<f64>, f64, f64)> = balls_world
            .iter()
            .map(|(c, r, a)| (view.to_camera(c), *r, *a))
            .collect();
        if let Some((c, r)) = s.occluder {
            balls.push((view.to_camera(&c), r, cell.look.sphere_albedo));
        }
        let projector_c = projector_position(cell);
        Self {
            projector_w: view.to_world(&projector_c),
            projector_c,
            board_normal_c: pose_cam_world.rotation * -Vector3::z(),
            depth_mm: s.table_depth_mm,
            balls,
            view,
        }
    }

    /// The board, or the table around it, where the ray through `n` meets it.
    fn ground(&self, n: Vector2<f64>) -> Option<Hit> {
        let (p, range, cosv) = self.view.hit(n)?;
        let (albedo, edge) = self.view.print.albedo(p.x, p.y);
        let border = self.view.print.border(p.x, p.y);
        let hit = |p_w: Vector3<f64>, range_mm, cos_view, albedo, on| Hit {
            p_w,
            p_c: self.view.to_camera(&p_w),
            normal_c: self.board_normal_c,
            albedo,
            range_mm,
            cos_view,
            on,
            edge_mm: edge,
            // The plate's outline is a depth edge only where the table lies behind it.
            outline_mm: if self.depth_mm == 0.0 {
                f64::INFINITY
            } else {
                border.abs()
            },
            silhouette_mm: f64::INFINITY,
        };
        if border >= 0.0 {
            return Some(hit(p, range, cosv, albedo, On::Plate));
        }
        if self.depth_mm == 0.0 {
            return Some(hit(p, range, cosv, albedo, On::Table));
        }
        // Past the plate's edge the ray goes on to the table behind it.
        let (pt, range_t, cos_t) = self.view.hit_at(n, self.depth_mm)?;
        Some(hit(pt, range_t, cos_t, self.view.print.table(), On::Table))
    }

    /// The nearest surface the ray through `n` meets.
    pub(super) fn hit(&self, n: Vector2<f64>) -> Option<Hit> {
        let mut best = self.ground(n);
        if self.balls.is_empty() {
            return best;
        }
        let dir = Vector3::new(n.x, n.y, 1.0);
        let len = dir.norm();
        let unit = dir / len;
        let mut silhouette = f64::INFINITY;
        for &(c, r, albedo) in &self.balls {
            let miss = (c - unit * c.dot(&unit)).norm();
            silhouette = silhouette.min((miss - r).abs());
            let Some(t) = ray_sphere(&Vector3::zeros(), &dir, &c, r) else {
                continue;
            };
            let range = t * len;
            if best.is_none_or(|b| range < b.range_mm) {
                let p_c = dir * t;
                let normal_c = (p_c - c) / r;
                best = Some(Hit {
                    p_w: self.view.to_world(&p_c),
                    p_c,
                    normal_c,
                    albedo,
                    range_mm: range,
                    cos_view: normal_c.dot(&-unit).max(0.0),
                    on: On::Ball,
                    edge_mm: f64::INFINITY,
                    outline_mm: f64::INFINITY,
                    silhouette_mm: f64::INFINITY,
                });
            }
        }
        if let Some(b) = best.as_mut() {
            b.silhouette_mm = silhouette;
        }
        best
    }

    /// The laser light the hit returns: its albedo times the irradiance where the projector
    /// reaches it, nothing in shadow.
    pub(super) fn laser_returned(&self, h: &Hit) -> f64 {
        if self.lit(h) {
            h.albedo * self.laser(h)
        } else {
            0.0
        }
    }

    /// Whether the projector's light reaches the hit: a ball turned away or in the way, or
    /// the plate in the way of the table behind it, shadows it.
    fn lit(&self, h: &Hit) -> bool {
        let to_projector = self.projector_c - h.p_c;
        if h.on == On::Ball && h.normal_c.dot(&to_projector) <= 0.0 {
            return false;
        }
        if h.on == On::Table && self.depth_mm > 0.0 {
            // The segment from the projector down to the table crosses the board's plane
            // where the plate may stand.
            let (a, b) = (self.projector_w, h.p_w);
            let t = (0.0 - a.z) / (b.z - a.z);
            if (0.0..1.0).contains(&t) {
                let q = a + (b - a) * t;
                if self.view.print.on_plate(q.x, q.y) {
                    return false;
                }
            }
        }
        let seg = h.p_c - self.projector_c;
        self.balls.iter().all(|&(c, r, _)| {
            // A ball shadows the point if the segment projector → point passes through it
            // before reaching the point (the ball the point lies on excepted).
            let on_this = h.on == On::Ball && ((h.p_c - c).norm() - r).abs() < 1e-6;
            on_this || ray_sphere(&self.projector_c, &seg, &c, r).is_none_or(|t| t >= 1.0 - 1e-9)
        })
    }

    /// The laser's irradiance at a lit hit (before its albedo): the sheet, and its ghost.
    fn laser(&self, h: &Hit) -> f64 {
        let cell = self.view.cell;
        let main = sheet(cell, &h.p_c, &h.normal_c, &self.projector_c);
        match cell.look.ghost {
            Some(g) => {
                let shifted = h.p_c - cell.laser_plane.normal * g.offset_mm;
                main + g.gain * sheet(cell, &shifted, &h.normal_c, &self.projector_c)
            }
            None => main,
        }
    }

    /// Whether a hit lies near the sheet (or its ghost), within `reach_mm`.
    pub(super) fn near_sheet(&self, h: &Hit, reach_mm: f64) -> bool {
        let cell = self.view.cell;
        let d = plane_distance(cell, &h.p_c);
        d.abs() < reach_mm
            || cell
                .look
                .ghost
                .is_some_and(|g| (d - g.offset_mm).abs() < reach_mm)
    }
}
