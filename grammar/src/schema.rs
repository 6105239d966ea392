//! What the language knows about the world: the record and context fields with their types,
//! the object classes and class groups, DENM cause names, and the built-in functions with
//! their signatures. The checker and the runtime both read these tables, so they agree.

use crate::ast::Type;

/// Fields of a context record (one object observation), readable as `o.FIELD`.
pub const OBJECT_FIELDS: &[(&str, Type)] = &[
    ("ts", Type::Time),
    ("object", Type::String),
    ("class", Type::String),
    ("lat", Type::Angle),
    ("lon", Type::Angle),
    ("frame", Type::Number),
    ("score", Type::Number),
    ("speed_mps", Type::Speed),
    ("heading_deg", Type::Angle),
    ("lane", Type::String),
    ("lane_index", Type::Number),
    ("lateral_offset_m", Type::Length),
    ("temp_c", Type::Temperature),
    ("source", Type::String),
];

/// List-valued record fields (`o.u[0]`): name and element type.
pub const OBJECT_LIST_FIELDS: &[(&str, Type)] = &[("u", Type::Number), ("bbox", Type::Number)];

/// Fields of the frame context, readable as `context.FIELD`.
pub const CONTEXT_FIELDS: &[(&str, Type)] = &[
    ("weather", Type::String),
    ("weather_confidence", Type::Number),
    ("light", Type::String),
    ("light_confidence", Type::Number),
    ("road", Type::String),
    ("road_confidence", Type::Number),
    ("thermal_ambient_c", Type::Temperature),
];

/// The values each string field of the frame context takes: the labels of the context
/// classifier (`roadctx_fusion::context`), which `fuse`, `synth` and the records' top-level
/// `weather`, `light`, `road` carry. Comparing such a field with another constant is `E0146`.
pub const CONTEXT_VALUES: &[(&str, &[&str])] = &[
    ("weather", &["clear", "rain", "fog", "snow"]),
    ("light", &["day", "night"]),
    ("road", &["highway", "urban"]),
];

/// The values `context.FIELD` takes, for a string field with a closed set of values.
pub fn context_values(name: &str) -> Option<&'static [&'static str]> {
    CONTEXT_VALUES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, v)| *v)
}

/// The type of `o.FIELD`, if the field exists.
pub fn object_field(name: &str) -> Option<Type> {
    OBJECT_FIELDS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| t.clone())
        .or_else(|| {
            OBJECT_LIST_FIELDS
                .iter()
                .find(|(n, _)| *n == name)
                .map(|(_, t)| Type::List(Box::new(t.clone())))
        })
}

/// The type of `context.FIELD`, if the field exists.
pub fn context_field(name: &str) -> Option<Type> {
    CONTEXT_FIELDS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| t.clone())
}

/// Object classes (the `class` field of records).
pub const CLASSES: &[&str] = &[
    "car",
    "van",
    "truck",
    "bus",
    "motorbike",
    "bicycle",
    "pedestrian",
];

/// Class groups usable in class filters, and the classes they stand for.
pub const CLASS_GROUPS: &[(&str, &[&str])] = &[
    ("vehicle", &["car", "van", "truck", "bus", "motorbike"]),
    ("vru", &["bicycle", "pedestrian"]),
];

/// The classes a class-filter name stands for (a class, or the members of a group).
pub fn expand_class(name: &str) -> Option<Vec<&'static str>> {
    if let Some(c) = CLASSES.iter().find(|c| **c == name) {
        return Some(vec![*c]);
    }
    CLASS_GROUPS
        .iter()
        .find(|(g, _)| *g == name)
        .map(|(_, members)| members.to_vec())
}

/// DENM cause codes by name (ETSI EN 302 637-3 / TS 102 894-2 CauseCodeType).
pub const DENM_CAUSES: &[(&str, u8)] = &[
    ("trafficCondition", 1),
    ("accident", 2),
    ("roadworks", 3),
    ("adverseWeatherCondition_Adhesion", 6),
    ("hazardousLocation_SurfaceCondition", 9),
    ("hazardousLocation_ObstacleOnTheRoad", 10),
    ("hazardousLocation_AnimalOnTheRoad", 11),
    ("humanPresenceOnTheRoad", 12),
    ("wrongWayDriving", 14),
    ("rescueAndRecoveryWorkInProgress", 15),
    ("adverseWeatherCondition_ExtremeWeatherCondition", 17),
    ("adverseWeatherCondition_Visibility", 18),
    ("adverseWeatherCondition_Precipitation", 19),
    ("slowVehicle", 26),
    ("dangerousEndOfQueue", 27),
    ("vehicleBreakdown", 91),
    ("postCrash", 92),
    ("humanProblem", 93),
    ("stationaryVehicle", 94),
    ("emergencyVehicleApproaching", 95),
    ("hazardousLocation_DangerousCurve", 96),
    ("collisionRisk", 97),
    ("signalViolation", 98),
    ("dangerousSituation", 99),
];

/// The DENM cause code of a cause name.
pub fn denm_cause(name: &str) -> Option<u8> {
    DENM_CAUSES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, c)| *c)
}

/// An argument or result kind in a built-in signature.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArgKind {
    /// An object binding.
    Object,
    /// Any quantity or number; all arguments marked `Same` must have one type, which is the
    /// result type when the result is `Same`.
    Same,
    /// A fixed type.
    Is(&'static Type),
    /// A list of numbers.
    NumberList,
}

/// A built-in function.
#[derive(Debug, Clone, Copy)]
pub struct Builtin {
    /// Name as called.
    pub name: &'static str,
    /// Argument kinds; with `variadic`, the last kind repeats (at least once).
    pub args: &'static [ArgKind],
    /// Whether the last argument kind repeats.
    pub variadic: bool,
    /// Result kind.
    pub result: ArgKind,
    /// One line for docs and hover.
    pub doc: &'static str,
}

/// The built-in functions.
pub const BUILTINS: &[Builtin] = &[
    Builtin {
        name: "abs",
        args: &[ArgKind::Same],
        variadic: false,
        result: ArgKind::Same,
        doc: "absolute value, same type as its argument",
    },
    Builtin {
        name: "min",
        args: &[ArgKind::Same, ArgKind::Same],
        variadic: true,
        result: ArgKind::Same,
        doc: "smallest of two or more values of one type",
    },
    Builtin {
        name: "max",
        args: &[ArgKind::Same, ArgKind::Same],
        variadic: true,
        result: ArgKind::Same,
        doc: "largest of two or more values of one type",
    },
    Builtin {
        name: "distance",
        args: &[ArgKind::Object, ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Length),
        doc: "haversine distance between two objects' lat/lon (R = 6 371 000 m)",
    },
    Builtin {
        name: "inside",
        args: &[ArgKind::Object, ArgKind::Is(&Type::String)],
        variadic: false,
        result: ArgKind::Is(&Type::Bool),
        doc: "the object's position is inside the named zone of the site file",
    },
    Builtin {
        name: "lateral_offset",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Length),
        doc: "signed offset from the lane centre: the record's field, else from the site lanes",
    },
    Builtin {
        name: "lane_of",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::String),
        doc: "the object's lane: the record's field, else from the site lanes",
    },
    Builtin {
        name: "lane_half_width",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Length),
        doc: "half the width of the object's lane: from the site, else estimated from trajectories",
    },
    Builtin {
        name: "lane_change",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Bool),
        doc: "the object changed to an adjacent lane within the last second (flicker at the boundary and a road's segments never count)",
    },
    Builtin {
        name: "lane_from",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::String),
        doc: "the lane the object left in the lane change `lane_change(o)` reports",
    },
    Builtin {
        name: "lane_to",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::String),
        doc: "the lane the object entered in the lane change `lane_change(o)` reports",
    },
    Builtin {
        name: "lane_change_direction",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::String),
        doc: "`left` or `right`: the side the object moved to in the lane change `lane_change(o)` reports",
    },
    Builtin {
        name: "lane_heading",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Angle),
        doc: "the direction of travel of the object's lane where the object is, degrees clockwise from north (site or learned lanes)",
    },
    Builtin {
        name: "wrong_way",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Bool),
        doc: "the object's heading is more than 120 deg off its lane's direction of travel (a wrong-way driver)",
    },
    Builtin {
        name: "lane_allows",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Bool),
        doc: "the object's lane is for its class (the site lane's `allows` list; true without one)",
    },
    Builtin {
        name: "gap_ahead",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Length),
        doc: "distance along the lane to the nearest object ahead in the same lane (centre to centre; null when none)",
    },
    Builtin {
        name: "time_gap_ahead",
        args: &[ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Duration),
        doc: "`gap_ahead(o)` over the object's speed: the time gap to the object ahead in its lane",
    },
    Builtin {
        name: "same_lane",
        args: &[ArgKind::Object, ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Bool),
        doc: "both objects are in the same lane",
    },
    Builtin {
        name: "ahead_of",
        args: &[ArgKind::Object, ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Bool),
        doc: "the first object is ahead of the second along the second's heading",
    },
    Builtin {
        name: "heading_diff",
        args: &[ArgKind::Object, ArgKind::Object],
        variadic: false,
        result: ArgKind::Is(&Type::Angle),
        doc: "absolute heading difference in [0 deg, 180 deg]",
    },
    Builtin {
        name: "weighted",
        args: &[ArgKind::NumberList, ArgKind::NumberList],
        variadic: false,
        result: ArgKind::Is(&Type::Number),
        doc: "weighted sum of a list of numbers (e.g. `o.u`) with a list of weights",
    },
];

/// The built-in function called `name`.
pub fn builtin(name: &str) -> Option<&'static Builtin> {
    BUILTINS.iter().find(|b| b.name == name)
}
