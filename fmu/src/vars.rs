//! The variable table: one source of truth for `modelDescription.xml`
//! (names, units, causality, variability, initial, start, range) and for the
//! runtime checks of the FMI layer (type, who may set what, when, in range).
//!
//! The value reference of a variable is its index in the table; every value
//! lives in one `Vec<f64>` indexed the same way (Integer and Boolean values
//! are stored exactly as `f64`).

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VarType {
    Real,
    Integer,
    Boolean,
}

impl VarType {
    pub fn xml(&self) -> &'static str {
        match self {
            VarType::Real => "Real",
            VarType::Integer => "Integer",
            VarType::Boolean => "Boolean",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Causality {
    Parameter,
    Input,
    Output,
}

impl Causality {
    pub fn xml(&self) -> &'static str {
        match self {
            Causality::Parameter => "parameter",
            Causality::Input => "input",
            Causality::Output => "output",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variability {
    Fixed,
    Discrete,
    Continuous,
}

impl Variability {
    pub fn xml(&self) -> &'static str {
        match self {
            Variability::Fixed => "fixed",
            Variability::Discrete => "discrete",
            Variability::Continuous => "continuous",
        }
    }
}

/// One scalar variable of an FMU.
#[derive(Clone, Debug, PartialEq)]
pub struct Var {
    pub name: String,
    pub ty: VarType,
    pub causality: Causality,
    pub variability: Variability,
    /// Start value (parameters and inputs; outputs are `calculated`).
    pub start: Option<f64>,
    pub unit: Option<&'static str>,
    pub description: String,
    pub min: Option<f64>,
    pub max: Option<f64>,
}

impl Var {
    /// `initial` attribute: parameters `exact`, outputs `calculated`,
    /// inputs none (FMI 2.0 forbids it there).
    pub fn initial(&self) -> Option<&'static str> {
        match self.causality {
            Causality::Parameter => Some("exact"),
            Causality::Output => Some("calculated"),
            Causality::Input => None,
        }
    }

    /// Whether `x` is a legal value of this variable (type and range).
    pub fn check(&self, x: f64) -> Result<(), String> {
        match self.ty {
            VarType::Real if !x.is_finite() => {
                return Err(format!("{} = {x}: must be a finite number", self.name))
            }
            VarType::Boolean if x != 0.0 && x != 1.0 => {
                return Err(format!("{} = {x}: not a Boolean", self.name))
            }
            _ => {}
        }
        if let Some(lo) = self.min {
            if x < lo {
                return Err(format!("{} = {x}: below its minimum {lo}", self.name));
            }
        }
        if let Some(hi) = self.max {
            if x > hi {
                return Err(format!("{} = {x}: above its maximum {hi}", self.name));
            }
        }
        Ok(())
    }
}

/// SI units used by the tables; each becomes a `<Unit>` with its base units.
pub const UNITS: &[(&str, &str)] = &[
    ("m", r#"m="1""#),
    ("rad", r#"rad="1""#),
    ("m/s", r#"m="1" s="-1""#),
    ("rad/s", r#"rad="1" s="-1""#),
];

/// Builder for a table; value references are assigned in push order.
#[derive(Default)]
pub struct Table {
    pub vars: Vec<Var>,
}

impl Table {
    fn push(&mut self, v: Var) -> u32 {
        self.vars.push(v);
        (self.vars.len() - 1) as u32
    }

    /// Add the components `k = 1..=n` of a vector with `add`; returns the
    /// first one's value reference (the others follow it contiguously).
    pub fn vector(&mut self, n: usize, mut add: impl FnMut(&mut Table, usize) -> u32) -> u32 {
        let first = self.vars.len() as u32;
        for k in 1..=n {
            add(self, k);
        }
        first
    }

    pub fn param(
        &mut self,
        name: impl Into<String>,
        ty: VarType,
        start: f64,
        unit: Option<&'static str>,
        description: impl Into<String>,
    ) -> u32 {
        self.push(Var {
            name: name.into(),
            ty,
            causality: Causality::Parameter,
            variability: Variability::Fixed,
            start: Some(start),
            unit,
            description: description.into(),
            min: None,
            max: None,
        })
    }

    pub fn input(
        &mut self,
        name: impl Into<String>,
        ty: VarType,
        start: f64,
        unit: Option<&'static str>,
        description: impl Into<String>,
    ) -> u32 {
        let variability = if ty == VarType::Real {
            Variability::Continuous
        } else {
            Variability::Discrete
        };
        self.push(Var {
            name: name.into(),
            ty,
            causality: Causality::Input,
            variability,
            start: Some(start),
            unit,
            description: description.into(),
            min: None,
            max: None,
        })
    }

    pub fn output(
        &mut self,
        name: impl Into<String>,
        ty: VarType,
        unit: Option<&'static str>,
        description: impl Into<String>,
    ) -> u32 {
        let variability = if ty == VarType::Real {
            Variability::Continuous
        } else {
            Variability::Discrete
        };
        self.push(Var {
            name: name.into(),
            ty,
            causality: Causality::Output,
            variability,
            start: None,
            unit,
            description: description.into(),
            min: None,
            max: None,
        })
    }

    /// Set the range of the last pushed variable.
    pub fn range(&mut self, min: Option<f64>, max: Option<f64>) {
        let v = self.vars.last_mut().expect("a variable was pushed");
        v.min = min;
        v.max = max;
    }

    /// Start values of every variable (0 for outputs until computed).
    pub fn start_values(&self) -> Vec<f64> {
        self.vars.iter().map(|v| v.start.unwrap_or(0.0)).collect()
    }
}

/// Units of a body velocity `[v; ω]` component (1-based index).
pub fn twist_unit(k: usize) -> &'static str {
    if k <= 3 {
        "m/s"
    } else {
        "rad/s"
    }
}
