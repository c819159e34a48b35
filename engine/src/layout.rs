//! Rust values that declare their WGSL twins, so an env's widths, `State`, `Params` and constants
//! are written once, in Rust, and the kernel's preamble is generated from them.
//!
//! - [`wgsl_struct!`](crate::wgsl_struct) wraps a `#[repr(C)]` struct definition and makes it a
//!   [`WgslType`]: its WGSL declaration and its Rust field offsets (which tests hold against
//!   naga's layout of the generated WGSL).
//! - [`wgsl_consts!`](crate::wgsl_consts) wraps `const` items and makes a function that declares
//!   them in a [`Preamble`].

use crate::spec::EnvSpec;
use std::fmt::Write;

/// A Rust type with a WGSL twin of the same size and layout (all words 4 bytes).
pub trait WgslType {
    /// The WGSL type name, e.g. `f32`, `array<f32, 3>` or a struct's name.
    fn wgsl_type() -> String;
    /// Declares what this type needs (a struct and the structs of its fields) in `out`.
    fn declare(_out: &mut Preamble) {}
}

impl WgslType for f32 {
    fn wgsl_type() -> String {
        "f32".into()
    }
}

impl WgslType for u32 {
    fn wgsl_type() -> String {
        "u32".into()
    }
}

impl<T: WgslType, const N: usize> WgslType for [T; N] {
    fn wgsl_type() -> String {
        format!("array<{}, {N}>", T::wgsl_type())
    }
    fn declare(out: &mut Preamble) {
        T::declare(out);
    }
}

/// A constant's value as a WGSL expression of its type.
pub trait WgslConst {
    fn wgsl_type(&self) -> String;
    fn wgsl_value(&self) -> String;
}

impl WgslConst for f32 {
    fn wgsl_type(&self) -> String {
        "f32".into()
    }
    /// Rust's shortest round-trip digits with the `f` suffix, so WGSL parses the same f32.
    fn wgsl_value(&self) -> String {
        assert!(self.is_finite(), "WGSL has no literal for {self}");
        format!("{self:?}f")
    }
}

impl WgslConst for u32 {
    fn wgsl_type(&self) -> String {
        "u32".into()
    }
    fn wgsl_value(&self) -> String {
        format!("{self}u")
    }
}

impl WgslConst for usize {
    /// Counts (array lengths, loop bounds) are `u32` on the WGSL side.
    fn wgsl_type(&self) -> String {
        "u32".into()
    }
    fn wgsl_value(&self) -> String {
        format!("{}u", u32::try_from(*self).expect("a WGSL count fits in u32"))
    }
}

impl WgslConst for bool {
    fn wgsl_type(&self) -> String {
        "bool".into()
    }
    fn wgsl_value(&self) -> String {
        self.to_string()
    }
}

/// Short float arrays are WGSL vectors (`vec3<f32>`: the math side's type); longer ones arrays.
impl<const N: usize> WgslConst for [f32; N] {
    fn wgsl_type(&self) -> String {
        if (2..=4).contains(&N) {
            format!("vec{N}<f32>")
        } else {
            format!("array<f32, {N}>")
        }
    }
    fn wgsl_value(&self) -> String {
        let items: Vec<String> = self.iter().map(|x| x.wgsl_value()).collect();
        format!("{}({})", WgslConst::wgsl_type(self), items.join(", "))
    }
}

/// The layout of one generated struct as Rust lays it out: size and field offsets in bytes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StructLayout {
    pub name: &'static str,
    pub size: usize,
    pub fields: Vec<(&'static str, usize)>,
}

/// A struct declared by [`wgsl_struct!`](crate::wgsl_struct).
pub trait WgslStruct: WgslType {
    fn rust_layout() -> StructLayout;
    /// Its numeric (f32 and u32) fields by name, padding (names starting `_`) left out: what a
    /// config can set of an env's `Params` and what a dataset records of them.
    fn scalars(&self) -> Vec<(&'static str, f64)>;
    /// Sets the numeric field `name`; an error names an unknown field (and the known ones) or a
    /// value the field cannot hold.
    fn set_scalar(&mut self, name: &str, value: f64) -> Result<(), String>;
}

/// A struct field as a number a config can name: f32 and u32 fields are; arrays and nested
/// structs are not.
pub trait Scalar {
    fn get(&self) -> Option<f64> {
        None
    }
    fn set(&mut self, _value: f64) -> Result<(), String> {
        Err("is not a number (an array or a struct)".into())
    }
}

impl Scalar for f32 {
    fn get(&self) -> Option<f64> {
        Some(*self as f64)
    }
    fn set(&mut self, value: f64) -> Result<(), String> {
        if !value.is_finite() || value.abs() > f32::MAX as f64 {
            return Err(format!("{value} is not a finite f32"));
        }
        *self = value as f32;
        Ok(())
    }
}

impl Scalar for u32 {
    fn get(&self) -> Option<f64> {
        Some(*self as f64)
    }
    fn set(&mut self, value: f64) -> Result<(), String> {
        if value.fract() != 0.0 || !(0.0..=u32::MAX as f64).contains(&value) {
            return Err(format!("{value} is not a whole number in 0..=4294967295"));
        }
        *self = value as u32;
        Ok(())
    }
}

impl<T, const N: usize> Scalar for [T; N] {}

/// WGSL declarations generated from Rust, put ahead of an env's own source: each struct once,
/// dependencies first, and constants in the order they were declared.
#[derive(Clone, Debug, Default)]
pub struct Preamble {
    text: String,
    structs: Vec<StructLayout>,
}

impl Preamble {
    /// The widths every env kernel uses: `OBS_DIM`, `PRIV_DIM` and `ACT_DIM` from the spec.
    pub fn for_spec(spec: &EnvSpec) -> Self {
        let mut p = Self::default();
        p.constant("OBS_DIM", &spec.obs_dim());
        p.constant("PRIV_DIM", &spec.priv_dim());
        p.constant("ACT_DIM", &spec.action_dim());
        p
    }

    /// `const NAME: T = value;`
    pub fn constant(&mut self, name: &str, value: &dyn WgslConst) {
        writeln!(self.text, "const {name}: {} = {};", value.wgsl_type(), value.wgsl_value()).unwrap();
    }

    /// Declares `T` (and, first, the structs it contains), once.
    pub fn declare<T: WgslType>(&mut self) {
        T::declare(self);
    }

    /// Called by [`wgsl_struct!`](crate::wgsl_struct)'s `declare`: the struct's WGSL, once.
    pub fn add_struct(&mut self, layout: StructLayout, members: &[(&str, String)]) {
        if self.structs.iter().any(|s| s.name == layout.name) {
            return;
        }
        writeln!(self.text, "struct {} {{", layout.name).unwrap();
        for (name, ty) in members {
            writeln!(self.text, "    {name}: {ty},").unwrap();
        }
        self.text.push_str("}\n");
        self.structs.push(layout);
    }

    /// The structs declared, with their Rust layouts (for the layout tests).
    pub fn structs(&self) -> &[StructLayout] {
        &self.structs
    }

    pub fn text(&self) -> &str {
        &self.text
    }
}

/// Wraps a `#[repr(C)]` struct of 4-byte words (f32, u32, arrays of them, other such structs)
/// and implements [`WgslType`] and [`WgslStruct`] for it. The definition is emitted unchanged.
///
/// A struct bound as a uniform (`Params`) may not hold arrays of scalars (WGSL wants a 16-byte
/// stride there): name its padding words one by one.
#[macro_export]
macro_rules! wgsl_struct {
    ($(#[$meta:meta])* $vis:vis struct $name:ident {
        $($(#[$fmeta:meta])* $fvis:vis $field:ident : $ty:ty),* $(,)?
    }) => {
        $(#[$meta])* $vis struct $name { $($(#[$fmeta])* $fvis $field: $ty),* }

        impl $crate::layout::WgslType for $name {
            fn wgsl_type() -> String {
                stringify!($name).into()
            }
            fn declare(out: &mut $crate::layout::Preamble) {
                $(<$ty as $crate::layout::WgslType>::declare(out);)*
                let members = [$((stringify!($field), <$ty as $crate::layout::WgslType>::wgsl_type())),*];
                out.add_struct(<$name as $crate::layout::WgslStruct>::rust_layout(), &members);
            }
        }

        impl $crate::layout::Scalar for $name {}

        impl $crate::layout::WgslStruct for $name {
            fn rust_layout() -> $crate::layout::StructLayout {
                $crate::layout::StructLayout {
                    name: stringify!($name),
                    size: ::std::mem::size_of::<$name>(),
                    fields: vec![$((stringify!($field), ::std::mem::offset_of!($name, $field))),*],
                }
            }
            fn scalars(&self) -> Vec<(&'static str, f64)> {
                let mut out = Vec::new();
                $(
                    let value = $crate::layout::Scalar::get(&self.$field);
                    if let (false, Some(v)) = (stringify!($field).starts_with('_'), value) {
                        out.push((stringify!($field), v));
                    }
                )*
                out
            }
            fn set_scalar(&mut self, name: &str, value: f64) -> Result<(), String> {
                $(
                    if name == stringify!($field) && !name.starts_with('_') {
                        return $crate::layout::Scalar::set(&mut self.$field, value).map_err(|e| format!("{name}: {e}"));
                    }
                )*
                let known: Vec<&str> = self.scalars().into_iter().map(|(n, _)| n).collect();
                Err(format!("unknown parameter '{name}' (known: {})", known.join(", ")))
            }
        }
    };
}

/// Wraps `const` items and defines `fn $decl(out: &mut Preamble)` that declares each in WGSL,
/// under its Rust name with `$prefix` before it. The items are emitted unchanged.
#[macro_export]
macro_rules! wgsl_consts {
    ($decl_vis:vis fn $decl:ident($prefix:literal) {
        $($(#[$meta:meta])* $vis:vis const $name:ident : $ty:ty = $value:expr;)*
    }) => {
        $($(#[$meta])* $vis const $name: $ty = $value;)*

        /// Declares this module's constants in a WGSL preamble.
        $decl_vis fn $decl(out: &mut $crate::layout::Preamble) {
            $(out.constant(concat!($prefix, stringify!($name)), &$name);)*
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    crate::wgsl_struct! {
        #[repr(C)]
        #[derive(Clone, Copy)]
        struct Inner {
            a: [f32; 3],
            n: u32,
        }
    }

    crate::wgsl_struct! {
        #[repr(C)]
        #[derive(Clone, Copy)]
        struct Outer {
            inner: Inner,
            more: [Inner; 2],
            x: f32,
        }
    }

    crate::wgsl_consts! {
        fn declare_consts("T_") {
            const SPEED: f32 = 0.25;
            const TINY: f32 = 1e-7;
            const COUNT: usize = 12;
            const SIDE: bool = true;
            const LO: [f32; 3] = [-0.35, 0.0, 4.0];
        }
    }

    #[test]
    fn structs_are_declared_once_dependencies_first() {
        let mut p = Preamble::default();
        p.declare::<Outer>();
        p.declare::<Inner>();
        let want = "struct Inner {\n    a: array<f32, 3>,\n    n: u32,\n}\n\
                    struct Outer {\n    inner: Inner,\n    more: array<Inner, 2>,\n    x: f32,\n}\n";
        assert_eq!(p.text(), want);
        let outer = &p.structs()[1];
        assert_eq!((outer.size, outer.fields.clone()), (52, vec![("inner", 0), ("more", 16), ("x", 48)]));
    }

    #[test]
    fn scalar_fields_are_named_and_set_and_the_rest_refused() {
        crate::wgsl_struct! {
            #[repr(C)]
            #[derive(Clone, Copy)]
            struct P {
                gain: f32,
                count: u32,
                _pad: u32,
                inner: Inner,
            }
        }
        let mut p = P { gain: 0.5, count: 3, _pad: 0, inner: Inner { a: [0.0; 3], n: 0 } };
        assert_eq!(p.scalars(), vec![("gain", 0.5), ("count", 3.0)]);
        p.set_scalar("gain", 2.25).unwrap();
        p.set_scalar("count", 7.0).unwrap();
        assert_eq!((p.gain, p.count), (2.25, 7));
        let e = p.set_scalar("gian", 1.0).unwrap_err();
        assert!(e.contains("'gian'") && e.contains("known: gain, count"), "{e}");
        assert!(p.set_scalar("count", 1.5).unwrap_err().contains("count: 1.5 is not a whole number"));
        assert!(p.set_scalar("count", -1.0).is_err());
        assert!(p.set_scalar("gain", f64::NAN).is_err());
        assert!(p.set_scalar("_pad", 1.0).unwrap_err().contains("unknown parameter '_pad'"));
        assert!(p.set_scalar("inner", 1.0).unwrap_err().contains("inner: is not a number"));
    }

    #[test]
    fn constants_parse_back_to_the_same_values() {
        let mut p = Preamble::default();
        declare_consts(&mut p);
        let want = "const T_SPEED: f32 = 0.25f;\nconst T_TINY: f32 = 1e-7f;\nconst T_COUNT: u32 = 12u;\n\
                    const T_SIDE: bool = true;\nconst T_LO: vec3<f32> = vec3<f32>(-0.35f, 0.0f, 4.0f);\n";
        assert_eq!(p.text(), want);
        crate::shader::validate("consts", p.text()).unwrap();
    }
}
