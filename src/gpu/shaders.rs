//! The WGSL sources in `shaders/`, compiled into the binary, and how a pipeline's source text is
//! composed from them. Pure string work: nothing here needs a GPU (the naga validation test uses it).
//!
//! ## Composition rules
//!
//! * **Includes.** A line `// #include "name.wgsl"` is replaced by the composed text of that file
//!   (recursively; each file is included at most once per composed shader, so diamond includes are
//!   fine). Library files such as `rng.wgsl` have no entry points and no bindings (`minibatch.wgsl`
//!   declares its bindings from a `// @spec` base, so that its includers place them).
//! * **Specialisation by rewriting `const`s.** A top-level line of the form
//!   `const NAME: TYPE = VALUE; // @spec ...` declares a specialisation constant with a default.
//!   [`compose`] rewrites its value for every `(NAME, value)` pair it is given; naming a constant
//!   that is not marked `// @spec` in the composed text is an error. We use this rather than WGSL
//!   `override` declarations because specialised values size function-scope arrays (register tiles)
//!   and `@workgroup_size`, and bound loops that the compiler should unroll; WGSL only allows
//!   const-expressions in the first, and one mechanism for all of them is simpler. The price is one
//!   shader module per specialisation, which [`crate::gpu::pipelines::PipelineCache`] caches.
//!   Every file is valid WGSL with its defaults, which the naga test checks.
//! * **Conditional blocks.** Lines between `// #if NAME` and `// #endif` (with an optional
//!   `// #else`) are kept only when the `// @spec` constant `NAME` (u32, i32 or bool) is nonzero
//!   after specialisation; blocks nest. Used where a variant needs extra bindings (an entry point's
//!   layout must not name bindings the simple variant lacks).

use std::collections::BTreeSet;
use std::fmt;

/// Every file of `shaders/`, by file name. `tests/gpu_shaders_validate.rs` checks that this list
/// and the directory agree.
pub const SHADERS: &[(&str, &str)] = &[
    ("adam.wgsl", include_str!("../../shaders/adam.wgsl")),
    ("copy.wgsl", include_str!("../../shaders/copy.wgsl")),
    ("dense.wgsl", include_str!("../../shaders/dense.wgsl")),
    ("elementwise.wgsl", include_str!("../../shaders/elementwise.wgsl")),
    ("gather.wgsl", include_str!("../../shaders/gather.wgsl")),
    ("math.wgsl", include_str!("../../shaders/math.wgsl")),
    ("minibatch.wgsl", include_str!("../../shaders/minibatch.wgsl")),
    ("mlp.wgsl", include_str!("../../shaders/mlp.wgsl")),
    ("policy.wgsl", include_str!("../../shaders/policy.wgsl")),
    ("ranges.wgsl", include_str!("../../shaders/ranges.wgsl")),
    ("reduce.wgsl", include_str!("../../shaders/reduce.wgsl")),
    ("rng.wgsl", include_str!("../../shaders/rng.wgsl")),
    ("rng_fill.wgsl", include_str!("../../shaders/rng_fill.wgsl")),
    ("tanh_gaussian.wgsl", include_str!("../../shaders/tanh_gaussian.wgsl")),
    ("targets.wgsl", include_str!("../../shaders/targets.wgsl")),
];

/// The raw text of a shader file.
pub fn raw(name: &str) -> Option<&'static str> {
    SHADERS.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}

/// A specialisation value; formatted as a WGSL literal of the constant's declared type.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SpecValue {
    U32(u32),
    I32(i32),
    F32(f32),
    Bool(bool),
}

impl SpecValue {
    fn literal(self, ty: &str) -> Result<String, ShaderError> {
        let lit = match (self, ty) {
            (SpecValue::U32(v), "u32") => format!("{v}u"),
            (SpecValue::I32(v), "i32") => format!("{v}i"),
            (SpecValue::F32(v), "f32") if v.is_finite() => format!("{v:?}f"),
            (SpecValue::Bool(v), "bool") => format!("{v}"),
            (v, t) => {
                return Err(ShaderError::Spec(format!("value {v:?} does not fit type `{t}`")));
            }
        };
        Ok(lit)
    }

    /// A key usable in hash maps (f32 by its bits).
    pub fn key(self) -> (u8, u32) {
        match self {
            SpecValue::U32(v) => (0, v),
            SpecValue::I32(v) => (1, v as u32),
            SpecValue::F32(v) => (2, v.to_bits()),
            SpecValue::Bool(v) => (3, v as u32),
        }
    }
}

impl From<u32> for SpecValue {
    fn from(v: u32) -> Self {
        SpecValue::U32(v)
    }
}
impl From<i32> for SpecValue {
    fn from(v: i32) -> Self {
        SpecValue::I32(v)
    }
}
impl From<f32> for SpecValue {
    fn from(v: f32) -> Self {
        SpecValue::F32(v)
    }
}
impl From<bool> for SpecValue {
    fn from(v: bool) -> Self {
        SpecValue::Bool(v)
    }
}

/// A composition error.
#[derive(Debug, Clone, PartialEq)]
pub enum ShaderError {
    UnknownShader(String),
    Spec(String),
}

impl fmt::Display for ShaderError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ShaderError::UnknownShader(n) => write!(f, "unknown shader file `{n}` (not in gpu::shaders::SHADERS)"),
            ShaderError::Spec(m) => write!(f, "shader specialisation: {m}"),
        }
    }
}

impl std::error::Error for ShaderError {}

fn include_target(line: &str) -> Option<&str> {
    let rest = line.trim().strip_prefix("//")?.trim_start().strip_prefix("#include")?.trim();
    rest.strip_prefix('"')?.strip_suffix('"')
}

fn expand(name: &str, seen: &mut BTreeSet<String>, out: &mut String) -> Result<(), ShaderError> {
    if !seen.insert(name.to_string()) {
        return Ok(());
    }
    let src = raw(name).ok_or_else(|| ShaderError::UnknownShader(name.to_string()))?;
    out.push_str(&format!("// ---- begin {name} ----\n"));
    for line in src.lines() {
        match include_target(line) {
            Some(inc) => expand(inc, seen, out)?,
            None => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    out.push_str(&format!("// ---- end {name} ----\n"));
    Ok(())
}

/// `(name, type)` of a `const NAME: TYPE = ...; // @spec` line.
fn spec_decl(line: &str) -> Option<(&str, &str)> {
    let (code, comment) = line.split_once("//")?;
    if !comment.trim_start().starts_with("@spec") {
        return None;
    }
    let rest = code.trim().strip_prefix("const ")?;
    let (name, rest) = rest.split_once(':')?;
    let (ty, _) = rest.split_once('=')?;
    Some((name.trim(), ty.trim()))
}

/// The specialisation constants of a composed shader: `(name, type, default line)`.
pub fn spec_constants(composed: &str) -> Vec<(String, String)> {
    composed.lines().filter_map(spec_decl).map(|(n, t)| (n.to_string(), t.to_string())).collect()
}

/// `NAME` of a `// #if NAME` line, `Some("")` for `// #else`, `None` otherwise; `// #endif` is
/// [`is_endif`].
fn directive(line: &str) -> Option<(&'static str, &str)> {
    let rest = line.trim().strip_prefix("//")?.trim_start();
    if let Some(n) = rest.strip_prefix("#if ") {
        Some(("if", n.trim()))
    } else if rest.trim_end() == "#else" {
        Some(("else", ""))
    } else if rest.trim_end() == "#endif" {
        Some(("endif", ""))
    } else {
        None
    }
}

/// The value of the `// @spec` constant `name` in `text` (after specialisation) as an integer.
fn spec_value(text: &str, name: &str) -> Result<i64, ShaderError> {
    for line in text.lines() {
        if let Some((n, _)) = spec_decl(line)
            && n == name
        {
            let (code, _) = line.split_once("//").unwrap_or((line, ""));
            let lit = code.split_once('=').map(|(_, v)| v.trim().trim_end_matches(';').trim()).unwrap_or("");
            let lit = lit.trim_end_matches(['u', 'i']);
            return match lit {
                "true" => Ok(1),
                "false" => Ok(0),
                v => v.parse::<i64>().map_err(|_| ShaderError::Spec(format!("`#if {name}`: `{v}` is not an integer"))),
            };
        }
    }
    Err(ShaderError::Spec(format!("`#if {name}`: no `// @spec` constant of that name")))
}

/// Apply the `// #if` blocks of a composed text.
fn conditionals(text: &str) -> Result<String, ShaderError> {
    if !text.lines().any(|l| directive(l).is_some()) {
        return Ok(text.to_string());
    }
    let mut out = String::with_capacity(text.len());
    // (this block's condition, whether the enclosing blocks are all active)
    let mut stack: Vec<(bool, bool)> = vec![];
    let active = |stack: &[(bool, bool)]| stack.last().is_none_or(|&(c, outer)| c && outer);
    for line in text.lines() {
        match directive(line) {
            Some(("if", name)) => {
                let outer = active(&stack);
                stack.push((spec_value(text, name)? != 0, outer));
            }
            Some(("else", _)) => {
                let top = stack.last_mut().ok_or_else(|| ShaderError::Spec("`#else` without `#if`".into()))?;
                top.0 = !top.0;
            }
            Some(_) => {
                stack.pop().ok_or_else(|| ShaderError::Spec("`#endif` without `#if`".into()))?;
            }
            None => {
                if active(&stack) {
                    out.push_str(line);
                    out.push('\n');
                }
            }
        }
    }
    if !stack.is_empty() {
        return Err(ShaderError::Spec("`#if` without `#endif`".into()));
    }
    Ok(out)
}

/// The full WGSL text of `name` with its includes expanded, the given specialisation constants
/// rewritten and the `// #if` blocks applied.
pub fn compose(name: &str, spec: &[(&str, SpecValue)]) -> Result<String, ShaderError> {
    let mut text = String::new();
    expand(name, &mut BTreeSet::new(), &mut text)?;
    if spec.is_empty() {
        return conditionals(&text);
    }
    let mut used = vec![false; spec.len()];
    let mut out = String::with_capacity(text.len() + 64);
    for line in text.lines() {
        let mut replaced = false;
        if let Some((cname, ty)) = spec_decl(line)
            && let Some(i) = spec.iter().position(|(n, _)| *n == cname)
        {
            if used[i] {
                return Err(ShaderError::Spec(format!("`{cname}` declared twice in {name}")));
            }
            used[i] = true;
            let lit = spec[i].1.literal(ty).map_err(|e| match e {
                ShaderError::Spec(m) => ShaderError::Spec(format!("`{cname}` in {name}: {m}")),
                e => e,
            })?;
            out.push_str(&format!("const {cname}: {ty} = {lit}; // @spec (specialised)\n"));
            replaced = true;
        }
        if !replaced {
            out.push_str(line);
            out.push('\n');
        }
    }
    if let Some(i) = used.iter().position(|u| !u) {
        return Err(ShaderError::Spec(format!(
            "`{}` is not a `// @spec` constant of {name} (it has: {})",
            spec[i].0,
            spec_constants(&text).iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", ")
        )));
    }
    conditionals(&out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn includes_and_specialisation() {
        let s = compose("rng_fill.wgsl", &[("WG", SpecValue::U32(128))]).unwrap();
        assert!(s.contains("fn philox4x32_10"));
        assert!(s.contains("const WG: u32 = 128u;"));
        assert!(!s.lines().any(|l| include_target(l).is_some()));
        assert_eq!(s.matches("fn philox4x32_10").count(), 1);
        assert!(compose("rng_fill.wgsl", &[("NOPE", 1u32.into())]).is_err());
        assert!(compose("rng_fill.wgsl", &[("WG", 1.5f32.into())]).is_err());
        assert!(compose("missing.wgsl", &[]).is_err());
        let consts = spec_constants(&compose("dense.wgsl", &[]).unwrap());
        assert!(consts.iter().any(|(n, t)| n == "BM" && t == "u32"));
    }

    #[test]
    fn conditional_blocks() {
        let src = "const A: u32 = 1u; // @spec\nconst B: bool = false; // @spec\n// #if A\nkeep1\n// #if B\ndrop1\n// #else\nkeep2\n// #endif\n// #else\ndrop2\n// #endif\nend\n";
        let out = conditionals(src).unwrap();
        assert_eq!(out, "const A: u32 = 1u; // @spec\nconst B: bool = false; // @spec\nkeep1\nkeep2\nend\n");
        let out = conditionals(&src.replace("A: u32 = 1u", "A: u32 = 0u")).unwrap();
        assert!(out.contains("drop2") && !out.contains("keep1") && !out.contains("keep2") && !out.contains("drop1"));
        assert!(conditionals("// #if A\nx\n").is_err());
        assert!(conditionals("const A: u32 = 1u; // @spec\n// #if A\nx\n").is_err());
        assert!(conditionals("// #endif\n").is_err());
        // The dense kernel's paired variant adds the second member's bindings.
        let single = compose("dense.wgsl", &[]).unwrap();
        let pair = compose("dense.wgsl", &[("PAIR", SpecValue::U32(1))]).unwrap();
        assert!(!single.contains("@binding(6)") && pair.contains("@binding(6)"));
    }
}
