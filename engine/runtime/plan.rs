//! The evaluation plan: the typed intermediate form a checked rule compiles into
//! ([`compile`](super::compile) builds it, [`eval`](super::eval) runs it). Parameters are
//! already constants, strings already symbols, units already SI, and every stateful node
//! (temporal operator, edge, hysteresis, window aggregate) owns a numbered monitor slot.

use super::obj::Sym;
use roadctx_grammar::ast::{AggFunc, Type};

/// Index of an object in the environment of an evaluation (the rule's own bindings first,
/// then the bindings of nested object sets).
pub type Slot = u8;

/// A numeric record field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NumField {
    /// `ts`, as seconds since the Unix epoch.
    Ts,
    /// `lat`.
    Lat,
    /// `lon`.
    Lon,
    /// `frame`.
    Frame,
    /// `score`.
    Score,
    /// `speed_mps`.
    Speed,
    /// `heading_deg`.
    Heading,
    /// `lane_index`.
    LaneIndex,
    /// `lateral_offset_m`.
    LateralOffset,
    /// `temp_c`.
    Temp,
}

/// A string record field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StrField {
    /// `object`.
    Object,
    /// `class`.
    Class,
    /// `lane`.
    Lane,
    /// `source`.
    Source,
}

/// A numeric context field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CtxNum {
    /// `weather_confidence`.
    WeatherConfidence,
    /// `light_confidence`.
    LightConfidence,
    /// `road_confidence`.
    RoadConfidence,
    /// `thermal_ambient_c`.
    ThermalAmbient,
}

/// A string context field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CtxStr {
    /// `weather`.
    Weather,
    /// `light`.
    Light,
    /// `road`.
    Road,
}

/// Arithmetic operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArOp {
    /// `+`.
    Add,
    /// `-`.
    Sub,
    /// `*`.
    Mul,
    /// `/`.
    Div,
}

/// Comparison operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CmpOp {
    /// `==`.
    Eq,
    /// `!=`.
    Ne,
    /// `<`.
    Lt,
    /// `<=`.
    Le,
    /// `>`.
    Gt,
    /// `>=`.
    Ge,
}

impl CmpOp {
    /// Applies the comparison (IEEE: any comparison with `NaN` except `!=` is false).
    #[inline]
    pub fn apply(self, a: f64, b: f64) -> bool {
        match self {
            CmpOp::Eq => a == b,
            CmpOp::Ne => a != b,
            CmpOp::Lt => a < b,
            CmpOp::Le => a <= b,
            CmpOp::Gt => a > b,
            CmpOp::Ge => a >= b,
        }
    }
    /// The operator as written.
    pub fn symbol(self) -> &'static str {
        match self {
            CmpOp::Eq => "==",
            CmpOp::Ne => "!=",
            CmpOp::Lt => "<",
            CmpOp::Le => "<=",
            CmpOp::Gt => ">",
            CmpOp::Ge => ">=",
        }
    }
    /// Words for a failed comparison: `is not below`.
    pub fn words(self) -> &'static str {
        match self {
            CmpOp::Eq => "equal to",
            CmpOp::Ne => "different from",
            CmpOp::Lt => "below",
            CmpOp::Le => "at most",
            CmpOp::Gt => "above",
            CmpOp::Ge => "at least",
        }
    }
}

/// A numeric expression.
#[derive(Debug, Clone, PartialEq)]
pub enum Num {
    /// A constant (literal or parameter), SI.
    Const(f64),
    /// A record field of a bound object.
    Field(Slot, NumField),
    /// `o.u[i]`.
    U(Slot, usize),
    /// `o.bbox[i]`.
    Bbox(Slot, usize),
    /// A context field.
    Ctx(CtxNum),
    /// `-x`.
    Neg(Box<Num>),
    /// `a op b`.
    Bin(ArOp, Box<Num>, Box<Num>),
    /// `abs(x)`.
    Abs(Box<Num>),
    /// `min(...)` (`max` when the flag is set).
    MinMax(bool, Vec<Num>),
    /// `distance(a, b)`, metres (haversine, R = 6 371 000 m).
    Distance(Slot, Slot),
    /// `lateral_offset(o)`.
    LateralOffset(Slot),
    /// `lane_half_width(o)`.
    LaneHalfWidth(Slot),
    /// `lane_heading(o)`: the direction of travel of the object's lane where it is, degrees.
    LaneHeading(Slot),
    /// `gap_ahead(o)`: distance along the lane to the nearest object ahead in it, metres.
    GapAhead(Slot),
    /// `time_gap_ahead(o)`: that distance over the object's speed, seconds.
    TimeGapAhead(Slot),
    /// `heading_diff(a, b)`.
    HeadingDiff(Slot, Slot),
    /// `weighted(values, weights)`.
    Weighted(Vec<Num>, Vec<Num>),
    /// `weighted(o.u, weights)`: the first `weights.len()` confidences.
    WeightedU(Slot, Vec<Num>),
    /// `count(set)`.
    Count(Box<Set>),
    /// `min/max/avg/sum(v for x: set)`.
    SetAgg(AggFunc, Box<Num>, Box<Set>),
    /// `f(v over D)`: over this key's frames in the window.
    WinAgg {
        /// Monitor slot.
        slot: usize,
        /// The aggregate.
        func: AggFunc,
        /// The value.
        value: Box<Num>,
        /// Window length, microseconds.
        window_us: i64,
    },
    /// A Bool as 1 or 0 (for `count(e over D)`).
    FromBool(Box<Cond>),
}

/// A string expression.
#[derive(Debug, Clone, PartialEq)]
pub enum Str {
    /// A constant.
    Const(Sym),
    /// A record field.
    Field(Slot, StrField),
    /// A context field.
    Ctx(CtxStr),
    /// `lane_of(o)`.
    LaneOf(Slot),
    /// `lane_from(o)`: the lane of the lane change being reported.
    LaneFrom(Slot),
    /// `lane_to(o)`.
    LaneTo(Slot),
    /// `lane_change_direction(o)`: `left` or `right`.
    LaneDirection(Slot),
}

/// A condition.
#[derive(Debug, Clone, PartialEq)]
pub enum Cond {
    /// A constant.
    Const(bool),
    /// A numeric comparison.
    Cmp(CmpOp, Num, Num),
    /// A numeric comparison with a constant right side (a peephole form of `Cmp`).
    CmpK(CmpOp, Num, f64),
    /// String equality (`true`) or inequality.
    StrEq(bool, Str, Str),
    /// Object identity (`x == o` / `x != o`).
    ObjEq(bool, Slot, Slot),
    /// Bool equality.
    BoolEq(bool, Box<Cond>, Box<Cond>),
    /// `x in [..]` for numbers.
    InNum(Num, Vec<Num>),
    /// `x in [..]` for strings.
    InStr(Str, Vec<Str>),
    /// Every item holds; the flag says whether the item is stateful (never skipped).
    And(Vec<(Cond, bool)>),
    /// Some item holds; the flag as for `And`.
    Or(Vec<(Cond, bool)>),
    /// `not c`.
    Not(Box<Cond>),
    /// At least `k` items hold.
    KOf(Num, Vec<Cond>),
    /// `for D { e }`.
    For {
        /// Monitor slot.
        slot: usize,
        /// D, microseconds.
        window_us: i64,
        /// The body.
        body: Box<Cond>,
    },
    /// `within D { e }`.
    Within {
        /// Monitor slot.
        slot: usize,
        /// D, microseconds.
        window_us: i64,
        /// The body.
        body: Box<Cond>,
    },
    /// `for D at least P { e }`.
    ForAtLeast {
        /// Monitor slot.
        slot: usize,
        /// D, microseconds.
        window_us: i64,
        /// P as a fraction.
        min: Num,
        /// The body.
        body: Box<Cond>,
    },
    /// `rising(e)` (`true`) / `falling(e)`.
    Edge {
        /// Monitor slot.
        slot: usize,
        /// Rising or falling.
        rising: bool,
        /// The body.
        body: Box<Cond>,
    },
    /// `v above T release R` (`above` = true) / `v below T release R`.
    Hyst {
        /// Monitor slot.
        slot: usize,
        /// Above or below.
        above: bool,
        /// The value.
        value: Num,
        /// Switch-on threshold.
        threshold: Num,
        /// Switch-off threshold.
        release: Num,
    },
    /// A condition whose values are recorded for coverage (`roadctx test --coverage`): its
    /// value is `body`'s; probe `id` indexes [`Plan::probes`]. Only a plan compiled with
    /// [`compile_with_probes`](super::compile::compile_with_probes) has probes.
    Probe {
        /// Index in [`Plan::probes`].
        id: usize,
        /// The condition.
        body: Box<Cond>,
    },
    /// `exists(set)`.
    Exists(Box<Set>),
    /// `forall(set)`.
    Forall(Box<Set>),
    /// `inside(o, "zone")`: zone index in the site (`None`: no such zone, always false).
    Inside(Slot, Option<usize>),
    /// `same_lane(a, b)`.
    SameLane(Slot, Slot),
    /// `lane_change(o)`: the object changed lanes less than the hold time ago.
    LaneChange(Slot),
    /// `wrong_way(o)`: the object's heading is more than 120° off its lane's direction.
    WrongWay(Slot),
    /// `lane_allows(o)`: the object's lane is for its class.
    LaneAllows(Slot),
    /// `ahead_of(a, b)`.
    AheadOf(Slot, Slot),
}

impl Cond {
    /// Whether evaluating this condition updates monitor state (so it may not be skipped).
    pub fn stateful(&self) -> bool {
        match self {
            Cond::For { .. }
            | Cond::Within { .. }
            | Cond::ForAtLeast { .. }
            | Cond::Edge { .. }
            | Cond::Hyst { .. } => true,
            Cond::Cmp(_, a, b) => a.stateful() || b.stateful(),
            Cond::CmpK(_, a, _) => a.stateful(),
            Cond::BoolEq(_, a, b) => a.stateful() || b.stateful(),
            Cond::InNum(a, l) => a.stateful() || l.iter().any(Num::stateful),
            Cond::And(v) | Cond::Or(v) => v.iter().any(|(_, s)| *s),
            Cond::Not(c) | Cond::Probe { body: c, .. } => c.stateful(),
            Cond::KOf(k, v) => k.stateful() || v.iter().any(Cond::stateful),
            _ => false,
        }
    }
}

impl Cond {
    /// The condition under its coverage probes.
    pub fn unprobed(&self) -> &Cond {
        match self {
            Cond::Probe { body, .. } => body.unprobed(),
            other => other,
        }
    }
}

impl Num {
    /// Whether evaluating this value updates monitor state.
    pub fn stateful(&self) -> bool {
        match self {
            Num::WinAgg { .. } => true,
            Num::Neg(a) | Num::Abs(a) => a.stateful(),
            Num::Bin(_, a, b) => a.stateful() || b.stateful(),
            Num::MinMax(_, v) | Num::Weighted(v, _) => v.iter().any(Num::stateful),
            Num::FromBool(c) => c.stateful(),
            _ => false,
        }
    }
}

impl AnyExpr {
    /// Whether evaluating this value updates monitor state.
    pub fn stateful(&self) -> bool {
        match self {
            AnyExpr::Num(n, _) => n.stateful(),
            AnyExpr::Bool(c) => c.stateful(),
            _ => false,
        }
    }
}

/// Which objects a class filter admits: empty = every class.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ClassFilter(pub Vec<Sym>);

impl ClassFilter {
    /// Whether `class` passes.
    #[inline]
    pub fn admits(&self, class: Sym) -> bool {
        self.0.is_empty() || self.0.contains(&class)
    }
}

/// The objects a quantifier or set aggregate ranges over.
#[derive(Debug, Clone, PartialEq)]
pub struct Set {
    /// The environment slot the set's binding occupies.
    pub slot: Slot,
    /// Class filter.
    pub classes: ClassFilter,
    /// Neighbourhood.
    pub scope: SetScope,
    /// `where c`.
    pub cond: Option<Cond>,
}

/// The neighbourhood of a [`Set`].
#[derive(Debug, Clone, PartialEq)]
pub enum SetScope {
    /// Every object of the frame.
    All,
    /// Inside a zone of the site (`None`: unknown zone, the set is empty).
    Zone(Option<usize>),
    /// Whose lane equals the string (through the frame's lane index).
    Lane(Str),
    /// Within the radius (metres, `<=`) of the object in the slot (through the latitude index).
    Radius(Num, Slot),
}

/// A value of any type, for event fields.
#[derive(Debug, Clone)]
pub enum AnyExpr {
    /// A number with its type (for units in messages).
    Num(Num, Type),
    /// A bool.
    Bool(Cond),
    /// A string.
    Str(Str),
    /// An object: its id.
    Obj(Slot),
    /// `objects(x: ...)`: the ids of the set's objects that satisfy its condition, nearest
    /// first to the rule's first bound object (ties, and rules without one, by id).
    Objects(Box<Set>),
}

/// What a rule ranges over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MatchKind {
    /// Once per frame.
    Frame,
    /// Once per object.
    Single,
    /// Pairs of distinct objects (each unordered pair once when the flag is set).
    Pair {
        /// `{a, b}`.
        unordered: bool,
    },
}

/// How a pair rule finds its candidate pairs without trying all of them.
#[derive(Debug, Clone, Default)]
pub struct PairJoin {
    /// Conjuncts on `a` alone.
    pub alpha_a: Vec<Cond>,
    /// Conjuncts on `b` alone.
    pub alpha_b: Vec<Cond>,
    /// A conjunct says both are in the same lane: join within lanes only.
    pub lane_key: bool,
    /// A conjunct says `distance(a, b) < R` (or `<=`): prune by latitude gap.
    pub radius: Option<Num>,
    /// Every other conjunct (including the lane and distance ones, evaluated exactly).
    pub rest: Vec<(Cond, bool)>,
}

/// One top-level conjunct of a rule's `when`, with its source text (for explain, why-not and
/// coverage).
#[derive(Debug, Clone)]
pub struct Conjunct {
    /// Source text.
    pub text: String,
    /// The compiled condition.
    pub cond: Cond,
    /// For a comparison: the sides' types and texts (to print values with units).
    pub sides: Option<(Type, String, String)>,
}

/// A compiled rule.
#[derive(Debug, Clone)]
pub struct RulePlan {
    /// Rule name.
    pub name: String,
    /// Declaring file.
    pub file: String,
    /// Line of the rule in its file (1-based).
    pub line: usize,
    /// Title.
    pub title: Option<String>,
    /// Severity keyword.
    pub severity: Option<&'static str>,
    /// DENM cause and sub-cause.
    pub denm: Option<(u8, Option<u8>)>,
    /// What the rule ranges over.
    pub kind: MatchKind,
    /// Class filters of the (one or two) patterns.
    pub classes: [ClassFilter; 2],
    /// The whole condition.
    pub when: Cond,
    /// Its top-level conjuncts (the `and` chain of `when`).
    pub conjuncts: Vec<Conjunct>,
    /// Pair join, for pair rules.
    pub join: Option<PairJoin>,
    /// Termination condition.
    pub until: Option<Cond>,
    /// Event name and fields.
    pub emit_name: String,
    /// Event fields in declaration order.
    pub emit: Vec<(String, AnyExpr)>,
    /// Suppression after an event ends, microseconds.
    pub suppress_us: i64,
    /// `update on change of ...`: the indexes in `emit` of the fields whose change (exact)
    /// sends an update; empty: any field's, numbers past the default resolution.
    pub update_on: Vec<usize>,
    /// Number of monitor slots per key.
    pub slots: usize,
    /// Kind of each monitor slot.
    pub slot_kinds: Vec<SlotKind>,
    /// Longest look-back, microseconds (parameters as compiled).
    pub horizon_us: i64,
}

/// What a monitor slot holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SlotKind {
    /// `for D`.
    For,
    /// `within D`.
    Within,
    /// `for D at least P`.
    ForAtLeast,
    /// `rising` / `falling`.
    Edge,
    /// Hysteresis.
    Hyst,
    /// Window aggregate.
    Win,
}

/// A compiled rule set.
#[derive(Debug, Clone, Default)]
pub struct Plan {
    /// Rules in file and source order.
    pub rules: Vec<RulePlan>,
    /// Whether any rule needs the frame's lane index.
    pub needs_lane_index: bool,
    /// Whether any rule needs the frame's latitude index.
    pub needs_lat_index: bool,
    /// Whether any rule uses lane geometry (`lateral_offset`, `lane_half_width`, `lane_of`).
    pub needs_lanes: bool,
    /// Whether any rule uses positions along lanes (`lane_heading`, `wrong_way`, `gap_ahead`,
    /// `time_gap_ahead`).
    pub needs_lane_geo: bool,
    /// Record fields (and `context`) the rules read, sorted.
    pub fields: Vec<String>,
    /// The coverage probes ([`Cond::Probe`]), by id.
    pub probes: Vec<ProbeSite>,
}

/// Where a coverage probe's condition is in the source.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeSite {
    /// Index of the rule in [`Plan::rules`].
    pub rule: usize,
    /// Source text, whitespace collapsed.
    pub text: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column (characters).
    pub column: usize,
    /// For a numeric comparison: the sides' type and texts (explain prints their values).
    pub sides: Option<(Type, String, String)>,
}

impl Plan {
    /// The fields a record parse must convert for this plan. With `events` (or any stateful
    /// rule or class filter) object ids and classes are interned too.
    pub fn projection(&self, events: bool) -> super::obj::Projection {
        let has = |f: &str| self.fields.iter().any(|x| x == f);
        let ids = events
            || has("object")
            || has("class")
            || self.rules.iter().any(|r| {
                r.slots > 0
                    || !r.classes[0].0.is_empty()
                    || !r.classes[1].0.is_empty()
                    || r.until.is_some()
            });
        super::obj::Projection {
            score: has("score"),
            speed: has("speed_mps"),
            heading: has("heading_deg"),
            lane: has("lane")
                || self
                    .rules
                    .iter()
                    .any(|r| r.join.as_ref().is_some_and(|j| j.lane_key)),
            lane_index: has("lane_index"),
            lateral: has("lateral_offset_m"),
            temp: has("temp_c"),
            u: has("u"),
            bbox: has("bbox"),
            source: has("source"),
            ctx: has("context"),
            ids: ids || self.needs_lanes,
        }
    }
}
