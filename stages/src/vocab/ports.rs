//! The port types: each names one type of the vocabulary, and [`Value`] carries any of them
//! on a port. The ports of the implicit source node `session` are here too, with its values in
//! the same order.

use std::sync::Arc;

use super::calibration::{Calibration, HandEye};
use super::camera::{CameraEstimate, Poses};
use super::images::{ImagePaths, Images};
use super::laser::{LaserPlane, StripeCentres};
use super::robot::RobotPoses;
use super::scan::{PointCloud, Scan};
use super::source::Source;
use super::views::Views;

/// A port of a stage kind: its name, the type that flows through it (one of [`TYPES`]) and,
/// for inputs, whether the node runs without it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Port {
    pub name: &'static str,
    pub ty: &'static str,
    pub optional: bool,
}

impl Port {
    /// A port the node cannot run without (every output is one).
    pub const fn required(name: &'static str, ty: &'static str) -> Self {
        Self {
            name,
            ty,
            optional: false,
        }
    }
}

/// A Rust type that flows on ports: its port type's name, and how it is carried as a
/// [`Value`]. Implemented for the types [`values!`] lists, and only for them.
pub trait PortType: Sized + Send + Sync + 'static {
    /// The port type's name, as `robocal explain` and the config errors show it.
    const NAME: &'static str;
    fn into_value(self) -> Value;
    fn from_value(v: &Value) -> Option<&Self>;
    /// The shared value itself, without a copy.
    fn shared(v: &Value) -> Option<Arc<Self>>;
}

/// The port types: each a variant of [`Value`] named as its port type, carrying its Rust type.
macro_rules! values {
    ($($variant:ident($ty:ty),)*) => {
        /// A value on a port.
        #[derive(Debug, Clone)]
        pub enum Value {
            $($variant(Arc<$ty>),)*
        }

        /// The port types, by name.
        pub const TYPES: &[&str] = &[$(stringify!($variant)),*];

        impl Value {
            /// The port type of this value.
            pub fn type_name(&self) -> &'static str {
                match self {
                    $(Value::$variant(_) => stringify!($variant),)*
                }
            }
        }

        $(
            impl PortType for $ty {
                const NAME: &'static str = stringify!($variant);
                fn into_value(self) -> Value {
                    Value::$variant(Arc::new(self))
                }
                fn from_value(v: &Value) -> Option<&Self> {
                    match v {
                        Value::$variant(x) => Some(x),
                        #[allow(unreachable_patterns)]
                        _ => None,
                    }
                }
                fn shared(v: &Value) -> Option<Arc<Self>> {
                    match v {
                        Value::$variant(x) => Some(Arc::clone(x)),
                        #[allow(unreachable_patterns)]
                        _ => None,
                    }
                }
            }
        )*
    };
}

values! {
    ImagePaths(ImagePaths),
    Images(Images),
    Views(Views),
    StripeCentres(StripeCentres),
    Camera(CameraEstimate),
    Poses(Poses),
    RobotPoses(RobotPoses),
    HandEye(HandEye),
    LaserPlane(LaserPlane),
    Calibration(Calibration),
    PointCloud(PointCloud),
    Sphere(Scan),
}

/// The ports of the implicit source node `session`.
pub const SOURCE: &[Port] = &[
    Port::required("board_images", ImagePaths::NAME),
    Port::required("stripe_images", ImagePaths::NAME),
    Port::required("scan_images", ImagePaths::NAME),
    Port::required("robot", RobotPoses::NAME),
    Port::required("scan_robot", RobotPoses::NAME),
];

/// The session's own values in the order of [`SOURCE`]; `None` where the session lacks one.
pub fn source_values(s: Source) -> Vec<Option<Value>> {
    vec![
        Some(s.board_images.into_value()),
        s.stripe_images.map(PortType::into_value),
        s.scan_images.map(PortType::into_value),
        s.robot.map(PortType::into_value),
        s.scan_robot.map(PortType::into_value),
    ]
}
