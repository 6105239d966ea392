//! The typed abstract syntax tree of a rule file, as produced by `parse` (text → tree) and
//! consumed by the checker, the formatter and the engine's runtime.
//!
//! Every node carries a [`Span`] (byte offsets into its file). Spans never take part in
//! equality: two trees are `==` when they say the same thing, wherever it was written, which is
//! what `parse(fmt(ast)) == ast` needs. Unit literals carry their canonical SI value
//! ([`Quantity::si`]: metres, m/s, seconds, °C, degrees, fraction for `%`) so that nothing
//! downstream converts units. Names are not resolved here: the checker resolves each
//! [`ExprKind::Name`] to a rule binding, a parameter or `context` (in that order).
//!
//! Stability: this tree is a contract with the runtime; it only grows (new variants, new
//! optional fields), enums are `#[non_exhaustive]`.

use serde::Serialize;
use std::hash::{Hash, Hasher};

/// A half-open byte range `start..end` into the source text of one file.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Span {
    /// First byte of the node.
    pub start: usize,
    /// One past the last byte of the node.
    pub end: usize,
}

impl Span {
    /// Builds a span from byte offsets.
    pub fn new(start: usize, end: usize) -> Self {
        Span { start, end }
    }
    /// The smallest span covering both `self` and `other`.
    pub fn to(self, other: Span) -> Span {
        Span::new(self.start.min(other.start), self.end.max(other.end))
    }
}

/// Spans are positions, not meaning: any two spans are equal.
impl PartialEq for Span {
    fn eq(&self, _other: &Span) -> bool {
        true
    }
}

impl Eq for Span {}

impl Hash for Span {
    fn hash<H: Hasher>(&self, _state: &mut H) {}
}

/// A value with the span where it was written.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Spanned<T> {
    /// The value.
    pub value: T,
    /// Where it was written.
    pub span: Span,
}

/// An identifier (`lane_crossing`, `o`, `speed_mps`).
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize)]
pub struct Ident {
    /// The identifier text.
    pub name: String,
    /// Where it was written.
    pub span: Span,
}

/// One parsed rule file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct File {
    /// The name the file was parsed under (usually its path as given).
    pub name: String,
    /// Top-level items in source order.
    pub items: Vec<Item>,
    /// Every comment of the file in source order (kept for `fmt`).
    pub comments: Vec<Comment>,
    /// The whole file.
    pub span: Span,
}

/// A `// ...` comment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comment {
    /// The text after `//`, without the line end.
    pub text: String,
    /// Whether code precedes the comment on its line (a trailing comment).
    pub trailing: bool,
    /// Whether a blank line follows the comment (kept by `fmt` for own-line comments).
    pub blank_after: bool,
    /// The comment, `//` included.
    pub span: Span,
}

/// A top-level item.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[non_exhaustive]
#[allow(clippy::large_enum_variant)] // few items per file; boxing would only add noise
pub enum Item {
    /// `include "other.rules"`.
    Include(Include),
    /// `site "junction_a.geojson" { name = value, ... }`.
    Site(Site),
    /// `param name: type = default in [lo, hi]`.
    Param(Param),
    /// `rule name { ... }`.
    Rule(Rule),
    /// `test "name" { ... }`.
    Test(Test),
}

/// `include "path"`: the items of another rule file, resolved relative to this file and never
/// outside the rules directory.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Include {
    /// The path as written.
    pub path: Spanned<String>,
    /// The whole item.
    pub span: Span,
}

/// `site "path.geojson" { param = value }`: the site file (lanes and zones, GeoJSON WGS84) and
/// per-site parameter overrides. The path is kept as written, relative to this file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Site {
    /// Path of the GeoJSON site file, as written.
    pub path: Spanned<String>,
    /// Parameter overrides for this site.
    pub overrides: Vec<ParamSet>,
    /// The whole item.
    pub span: Span,
}

/// `name = value`: a parameter override (in a site block or a test).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamSet {
    /// The parameter.
    pub name: Ident,
    /// Its new value (a constant expression).
    pub value: Expr,
    /// The whole assignment.
    pub span: Span,
}

/// `param name: type = default in [lo, hi]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Param {
    /// The parameter name (file-global, shared across includes).
    pub name: Ident,
    /// The declared type.
    pub ty: Spanned<Type>,
    /// The default value (a constant expression).
    pub default: Expr,
    /// The allowed range, both ends inclusive.
    pub range: Option<Range>,
    /// The whole item.
    pub span: Span,
}

/// `[lo, hi]`, both ends inclusive.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Range {
    /// Lower bound.
    pub lo: Expr,
    /// Upper bound.
    pub hi: Expr,
    /// The brackets and what is inside.
    pub span: Span,
}

/// A value type of the language. Quantities are dimensioned; `Percent` is a dimensionless
/// fraction (`50 %` is 0.5) and mixes freely with `Number`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize)]
#[non_exhaustive]
pub enum Type {
    /// A dimensionless number.
    Number,
    /// Metres.
    Length,
    /// Metres per second.
    Speed,
    /// Seconds.
    Duration,
    /// Degrees Celsius.
    Temperature,
    /// Degrees.
    Angle,
    /// A fraction (0.5 = 50 %).
    Percent,
    /// `true` / `false`.
    Bool,
    /// Text.
    String,
    /// An object of the current frame (a rule binding).
    Object,
    /// A point in event time (a record's `ts`).
    Time,
    /// A list of values of one type (`u`, `bbox`, `[1, 2]`).
    List(Box<Type>),
}

impl Type {
    /// The keyword that names this type in a `param` declaration, if it has one.
    pub fn keyword(&self) -> Option<&'static str> {
        Some(match self {
            Type::Number => "number",
            Type::Length => "length",
            Type::Speed => "speed",
            Type::Duration => "duration",
            Type::Temperature => "temperature",
            Type::Angle => "angle",
            Type::Percent => "percent",
            Type::Bool => "bool",
            Type::String => "string",
            _ => return None,
        })
    }
}

/// A unit as written after a number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[non_exhaustive]
pub enum Unit {
    /// `m`.
    M,
    /// `km`.
    Km,
    /// `m/s`.
    Mps,
    /// `km/h`.
    Kmh,
    /// `s`.
    S,
    /// `ms`.
    Ms,
    /// `min`.
    Min,
    /// `°C` or `degC`.
    DegC,
    /// `deg`.
    Deg,
    /// `%`.
    Percent,
}

impl Unit {
    /// The type of a quantity in this unit.
    pub fn ty(self) -> Type {
        match self {
            Unit::M | Unit::Km => Type::Length,
            Unit::Mps | Unit::Kmh => Type::Speed,
            Unit::S | Unit::Ms | Unit::Min => Type::Duration,
            Unit::DegC => Type::Temperature,
            Unit::Deg => Type::Angle,
            Unit::Percent => Type::Percent,
        }
    }
    /// Converts a value in this unit to the canonical unit of its type.
    pub fn to_si(self, v: f64) -> f64 {
        match self {
            Unit::M | Unit::Mps | Unit::S | Unit::DegC | Unit::Deg => v,
            Unit::Km => v * 1000.0,
            Unit::Kmh => v / 3.6,
            Unit::Ms => v / 1000.0,
            Unit::Min => v * 60.0,
            Unit::Percent => v / 100.0,
        }
    }
    /// The canonical spelling (`fmt` writes this).
    pub fn symbol(self) -> &'static str {
        match self {
            Unit::M => "m",
            Unit::Km => "km",
            Unit::Mps => "m/s",
            Unit::Kmh => "km/h",
            Unit::S => "s",
            Unit::Ms => "ms",
            Unit::Min => "min",
            Unit::DegC => "°C",
            Unit::Deg => "deg",
            Unit::Percent => "%",
        }
    }
}

/// A number with a unit: `15 m`, `0.5 m/s`, `300 ms`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Quantity {
    /// The number as written (`300` for `300 ms`).
    pub value: f64,
    /// The unit as written.
    pub unit: Unit,
    /// The value in the canonical unit of its type (`0.3` for `300 ms`).
    pub si: f64,
}

/// A literal value.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[non_exhaustive]
pub enum Literal {
    /// A dimensionless number: `0.5`, `3`.
    Number(f64),
    /// A number with a unit.
    Quantity(Quantity),
    /// `true` / `false`.
    Bool(bool),
    /// `"text"` (escapes resolved).
    String(String),
}

/// An expression with its span.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Expr {
    /// What the expression is.
    pub kind: ExprKind,
    /// Where it was written.
    pub span: Span,
}

/// The kinds of expression.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[non_exhaustive]
pub enum ExprKind {
    /// A literal.
    Literal(Literal),
    /// A name: a rule binding (`o`), a parameter (`debounce`) or `context`.
    Name(Ident),
    /// `base.field`: a record field of an object (`o.speed_mps`) or a context field
    /// (`context.weather`).
    Field {
        /// The object or `context`.
        base: Box<Expr>,
        /// The field name.
        field: Ident,
    },
    /// `base[index]`: an element of a list (`o.u[0]`), zero-based.
    Index {
        /// The list.
        base: Box<Expr>,
        /// The element index.
        index: Box<Expr>,
    },
    /// `[a, b, c]`.
    List(Vec<Expr>),
    /// `-x`, `not x`.
    Unary {
        /// The operator.
        op: UnaryOp,
        /// The operand.
        operand: Box<Expr>,
    },
    /// `a + b`, `a < b`, `a and b`, `a in [x, y]`...
    Binary {
        /// The operator.
        op: BinaryOp,
        /// Left operand.
        lhs: Box<Expr>,
        /// Right operand.
        rhs: Box<Expr>,
    },
    /// A built-in function call: `abs(x)`, `distance(a, b)`, `same_lane(a, b)`.
    Call {
        /// The function name.
        func: Ident,
        /// The arguments.
        args: Vec<Expr>,
    },
    /// `for D { e }`, `within D { e }`, `for D at least P { e }`: bounded past-time operators
    /// evaluated per binding key (object or pair) in event time.
    Temporal {
        /// Which operator.
        op: TemporalOp,
        /// The window length; `None` when written without one (an unbounded look-back, which
        /// the checker rejects).
        window: Option<Box<Expr>>,
        /// The condition.
        body: Box<Expr>,
    },
    /// `rising(e)` / `falling(e)`: `e` changed value between the previous frame of this binding
    /// and this one.
    Edge {
        /// Rising (false → true) or falling (true → false).
        kind: EdgeKind,
        /// The condition.
        body: Box<Expr>,
    },
    /// `count(x: object(...) in ... where c)`, `exists(...)`, `forall(...)`: over the objects of
    /// the current frame.
    Quantifier {
        /// count / exists / forall.
        kind: QuantifierKind,
        /// The objects ranged over and the condition on each.
        set: ObjectSet,
    },
    /// `avg(x.speed_mps for x: object(...) in ... where c)`: min/max/avg/sum of a value over the
    /// objects of the current frame that satisfy the set's condition.
    SetAggregate {
        /// The aggregate.
        func: AggFunc,
        /// The value aggregated (refers to the set's binding).
        value: Box<Expr>,
        /// The objects.
        set: ObjectSet,
    },
    /// `avg(o.speed_mps over 10 s)`: min/max/avg/sum/count of a value over this binding's own
    /// history in the window (`count` counts frames where a Bool value held).
    WindowAggregate {
        /// The aggregate.
        func: AggFunc,
        /// The value aggregated.
        value: Box<Expr>,
        /// The window length; `None` is an unbounded look-back (rejected by the checker).
        window: Option<Box<Expr>>,
    },
    /// `all_of { a, b }`, `any_of { a, b }`, `k_of(k) { a, b, c }`: decision-fusion combinators.
    Combinator {
        /// Which combinator (and `k` for `k_of`).
        kind: CombinatorKind,
        /// The conditions combined.
        items: Vec<Expr>,
    },
    /// `x above T release R` (true once `x > T`, until `x < R`) and `x below T release R`
    /// (true once `x < T`, until `x > R`): threshold hysteresis, state per binding key.
    Hysteresis {
        /// The monitored value.
        value: Box<Expr>,
        /// Above or below.
        direction: HysteresisDir,
        /// The threshold that switches the condition on.
        threshold: Box<Expr>,
        /// The threshold that switches it off again.
        release: Box<Expr>,
    },
}

/// Unary operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[non_exhaustive]
pub enum UnaryOp {
    /// `-x`.
    Neg,
    /// `not x`.
    Not,
}

/// Binary operators, loosest binding first: `or`; `and`; comparisons and `in`; `+ -`; `* /`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[non_exhaustive]
pub enum BinaryOp {
    /// `or`.
    Or,
    /// `and`.
    And,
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
    /// `x in [a, b, c]`: membership in a list.
    In,
    /// `+`.
    Add,
    /// `-`.
    Sub,
    /// `*`.
    Mul,
    /// `/`.
    Div,
}

impl BinaryOp {
    /// The operator as written.
    pub fn symbol(self) -> &'static str {
        match self {
            BinaryOp::Or => "or",
            BinaryOp::And => "and",
            BinaryOp::Eq => "==",
            BinaryOp::Ne => "!=",
            BinaryOp::Lt => "<",
            BinaryOp::Le => "<=",
            BinaryOp::Gt => ">",
            BinaryOp::Ge => ">=",
            BinaryOp::In => "in",
            BinaryOp::Add => "+",
            BinaryOp::Sub => "-",
            BinaryOp::Mul => "*",
            BinaryOp::Div => "/",
        }
    }
    /// Binding strength: higher binds tighter.
    pub fn precedence(self) -> u8 {
        match self {
            BinaryOp::Or => 1,
            BinaryOp::And => 2,
            BinaryOp::Eq
            | BinaryOp::Ne
            | BinaryOp::Lt
            | BinaryOp::Le
            | BinaryOp::Gt
            | BinaryOp::Ge
            | BinaryOp::In => 3,
            BinaryOp::Add | BinaryOp::Sub => 4,
            BinaryOp::Mul | BinaryOp::Div => 5,
        }
    }
}

/// Bounded past-time operators. Semantics (per binding key, frames in event time, `now` the
/// current frame's time, a window `D` covering `(now - D, now]`):
#[derive(Debug, Clone, PartialEq, Serialize)]
#[non_exhaustive]
pub enum TemporalOp {
    /// `for D { e }`: `e` held at every frame of this key since at least `now - D` (the key has
    /// been seen with `e` true continuously for a span of at least `D`).
    For,
    /// `within D { e }`: `e` held at some frame of this key in `(now - D, now]`.
    Within,
    /// `for D at least P { e }`: the key has been seen for at least `D`, and `e` held in at least
    /// the fraction `P` of its frames in `(now - D, now]` (tolerates dropped frames).
    ForAtLeast {
        /// The minimum fraction (a percent or a number in [0, 1]).
        min: Box<Expr>,
    },
}

/// Edge direction for [`ExprKind::Edge`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[non_exhaustive]
pub enum EdgeKind {
    /// `rising(e)`: false (or unseen) at the previous frame, true now.
    Rising,
    /// `falling(e)`: true at the previous frame, false now.
    Falling,
}

/// Quantifier kinds for [`ExprKind::Quantifier`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[non_exhaustive]
pub enum QuantifierKind {
    /// Number of objects in the set satisfying the condition (a `Number`).
    Count,
    /// Some object of the set satisfies the condition.
    Exists,
    /// Every object of the set satisfies the condition (true for an empty set).
    Forall,
    /// `objects(x: ...)`: the ids of the objects of the set that satisfy the condition, a list
    /// for an event field (nearest first to the rule's first bound object, ties by id).
    Objects,
}

/// Aggregate functions. Over an empty set or window `min`/`max`/`avg` have no value and the
/// comparison using them is false; `sum` and `count` are 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[non_exhaustive]
pub enum AggFunc {
    /// Smallest value.
    Min,
    /// Largest value.
    Max,
    /// Arithmetic mean.
    Avg,
    /// Sum.
    Sum,
    /// Number of frames where the (Bool) value held; window aggregates only.
    Count,
}

impl AggFunc {
    /// The function name as written.
    pub fn name(self) -> &'static str {
        match self {
            AggFunc::Min => "min",
            AggFunc::Max => "max",
            AggFunc::Avg => "avg",
            AggFunc::Sum => "sum",
            AggFunc::Count => "count",
        }
    }
}

/// `x: object(car, truck) in lane o.lane where c`: the objects of the current frame that a
/// quantifier or set aggregate ranges over. The set includes the rule's own bound objects;
/// exclude them with `x != o`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectSet {
    /// The name each object is bound to inside `scope` and `condition`.
    pub binding: Ident,
    /// Class filter as written (class names or groups such as `vehicle`); empty = any class.
    pub classes: Vec<Ident>,
    /// Where the objects are.
    pub scope: Scope,
    /// The condition on each object (`where c`); `None` = true.
    pub condition: Option<Box<Expr>>,
    /// The whole set expression.
    pub span: Span,
}

/// The neighbourhood of an [`ObjectSet`].
#[derive(Debug, Clone, PartialEq, Serialize)]
#[non_exhaustive]
pub enum Scope {
    /// Every object of the frame.
    All,
    /// `in zone "name"`: inside a zone polygon of the site file.
    Zone(Box<Expr>),
    /// `in lane e`: whose `lane` equals the String `e`.
    Lane(Box<Expr>),
    /// `within R of o`: within distance `R` (a Length) of the object `o`.
    Radius {
        /// The radius.
        radius: Box<Expr>,
        /// The centre object.
        center: Box<Expr>,
    },
}

/// Decision-fusion combinator kinds.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[non_exhaustive]
pub enum CombinatorKind {
    /// Every item holds.
    AllOf,
    /// At least one item holds.
    AnyOf,
    /// At least `k` items hold (`k_of(2) { ... }`).
    KOf(Box<Expr>),
}

/// Hysteresis direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[non_exhaustive]
pub enum HysteresisDir {
    /// `above T release R`, with `R <= T`.
    Above,
    /// `below T release R`, with `R >= T`.
    Below,
}

/// `rule name { ... }`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rule {
    /// The rule id (unique across the checked files).
    pub name: Ident,
    /// Metadata.
    pub meta: RuleMeta,
    /// The objects the rule is evaluated for; `None` = once per frame over the context only.
    pub matches: Option<Match>,
    /// The condition.
    pub when: Expr,
    /// The event emitted while the condition holds.
    pub emit: Option<Emit>,
    /// `until e`: the event ends when `e` holds (default: when `when` stops holding).
    pub until: Option<Expr>,
    /// The whole rule.
    pub span: Span,
}

/// The metadata lines of a rule; each may appear at most once, `fmt` writes them in this order.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct RuleMeta {
    /// `title "text"`.
    pub title: Option<Spanned<String>>,
    /// `severity info|warning|major|critical`.
    pub severity: Option<Spanned<Severity>>,
    /// `tags ["a", "b"]`.
    pub tags: Vec<Spanned<String>>,
    /// `denm cause 94 sub_cause 0` or `denm cause stationaryVehicle`.
    pub denm: Option<Denm>,
    /// `priority 10` (higher first).
    pub priority: Option<Spanned<i64>>,
    /// `suppress for D`: after an event of this rule and key ends, a new one is not started
    /// before `D` has passed.
    pub suppress: Option<Expr>,
    /// `update on change of f, g`: only changes of these emitted fields send an `update`
    /// (compared exactly); empty: any field's change, numbers past the default resolution.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub update_on: Vec<Ident>,
}

/// Rule severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[non_exhaustive]
pub enum Severity {
    /// `info`.
    Info,
    /// `warning`.
    Warning,
    /// `major`.
    Major,
    /// `critical`.
    Critical,
}

impl Severity {
    /// The keyword.
    pub fn keyword(self) -> &'static str {
        match self {
            Severity::Info => "info",
            Severity::Warning => "warning",
            Severity::Major => "major",
            Severity::Critical => "critical",
        }
    }
}

/// DENM (ETSI EN 302 637-3) cause code of the events of a rule.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Denm {
    /// The cause code (resolved from a name such as `stationaryVehicle` when written so).
    pub cause: Spanned<u8>,
    /// The cause name, when written as a name.
    pub cause_name: Option<Ident>,
    /// The sub-cause code.
    pub sub_cause: Option<Spanned<u8>>,
    /// The whole clause.
    pub span: Span,
}

/// What a rule ranges over: `match o: object(car)`, `match a: object, b: object` (ordered pairs of
/// distinct objects), `match {a, b}: object(vehicle)` (unordered pairs of distinct objects).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Match {
    /// One or two object patterns.
    pub patterns: Vec<ObjectPattern>,
    /// `{a, b}`: each unordered pair once (both patterns then have the same classes).
    pub unordered: bool,
    /// The whole clause.
    pub span: Span,
}

/// `o: object(car, truck)`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectPattern {
    /// The binding name.
    pub binding: Ident,
    /// Class filter as written (class names or groups); empty = any class.
    pub classes: Vec<Ident>,
    /// The pattern.
    pub span: Span,
}

/// `emit name { field: value, ... }`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Emit {
    /// The event type name.
    pub event: Ident,
    /// Named event fields.
    pub fields: Vec<FieldInit>,
    /// The whole clause.
    pub span: Span,
}

/// `name: value` in an emit, a record literal or an expectation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldInit {
    /// The field name.
    pub name: Ident,
    /// Its value.
    pub value: Expr,
    /// The whole `name: value`.
    pub span: Span,
}

/// `test "name" { ... }`: a rule unit test on a simulated clock. Times in a test are durations
/// from the clock start (`clock start "..."`; default: the first frame's `ts`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Test {
    /// The test name.
    pub name: Spanned<String>,
    /// Statements in order.
    pub body: Vec<TestStmt>,
    /// The whole test.
    pub span: Span,
}

/// A statement of a test block.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[non_exhaustive]
pub enum TestStmt {
    /// `params { name = value, ... }`: parameter overrides for this test.
    Params(Vec<ParamSet>, Span),
    /// `clock start "2026-01-15T08:00:00Z" period 100 ms`.
    Clock {
        /// RFC 3339 start time.
        start: Option<Spanned<String>>,
        /// Frame period (default 100 ms).
        period: Option<Expr>,
        /// The statement.
        span: Span,
    },
    /// `frames "fixture.jsonl"`: frames from a JSONL file of context records, relative to this
    /// rule file.
    Fixture(Spanned<String>),
    /// `at 2 s { object "a" { ... } ... }`: one frame.
    Frame(Frame),
    /// `every 100 ms from 0 s to 5 s { object "a" { ... } }`: the same frame repeated.
    Repeat {
        /// Period.
        every: Expr,
        /// First frame time.
        from: Expr,
        /// Last frame time (inclusive).
        to: Expr,
        /// The frame content (its `at` is unused and equal to `from`).
        frame: Frame,
        /// The statement.
        span: Span,
    },
    /// `expect ...`.
    Expect(Expect),
}

/// One frame of a test: its time, objects and context.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Frame {
    /// Frame time (a Duration from the clock start).
    pub at: Expr,
    /// `object "id" { field: value, ... }` records.
    pub objects: Vec<RecordLit>,
    /// `context { weather: "rain", ... }`.
    pub context: Vec<FieldInit>,
    /// The frame.
    pub span: Span,
}

/// `object "id" { class: "car", speed_mps: 0 m/s, ... }`: one context record.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordLit {
    /// The object id.
    pub id: Spanned<String>,
    /// Record fields (constant expressions; quantities in SI).
    pub fields: Vec<FieldInit>,
    /// The record.
    pub span: Span,
}

/// `expect [not] fired RULE [timing] [N times] [with { field: value }]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Expect {
    /// `expect not fired ...`.
    pub negated: bool,
    /// The rule whose events are expected.
    pub rule: Ident,
    /// When (default: at any time).
    pub timing: Timing,
    /// `N times`: exact number of event starts.
    pub times: Option<Expr>,
    /// Event fields the event must carry.
    pub with: Vec<FieldInit>,
    /// The statement.
    pub span: Span,
}

/// When an expected event starts.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[non_exhaustive]
pub enum Timing {
    /// At any time.
    Any,
    /// `at T [± TOL]` (also `+-`).
    At {
        /// Expected time.
        at: Expr,
        /// Tolerance (default 0 s).
        tolerance: Option<Expr>,
    },
    /// `before T` (strictly).
    Before(Expr),
    /// `after T` (strictly).
    After(Expr),
    /// `between T1 and T2` (inclusive).
    Between(Expr, Expr),
}
