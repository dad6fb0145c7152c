//! ONNX Runtime: finding the shared library, building sessions, reading signatures.
//!
//! Huginn loads ONNX Runtime at run time (`ort`'s `load-dynamic`) rather than linking it, so
//! that a build needs no binaries and a user picks the runtime that matches their GPU. The
//! library is found from `ORT_DYLIB_PATH`, or else from an installed `onnxruntime` Python
//! wheel (`pip install onnxruntime==1.32.0`, or `onnxruntime-gpu` for CUDA).

use crate::model::PairError;
use ort::environment::Environment;
use ort::session::Session;
use ort::value::{Outlet, TensorElementType, ValueType};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Where a model runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Device {
    /// ONNX Runtime's CPU provider.
    #[default]
    Cpu,
    /// The CUDA provider on this GPU; loading fails with a clear error when the runtime has
    /// no CUDA support or no GPU is there (never a silent fall-back to the CPU).
    Cuda(i32),
}

impl std::str::FromStr for Device {
    type Err = PairError;
    fn from_str(s: &str) -> Result<Self, PairError> {
        match s {
            "cpu" => Ok(Device::Cpu),
            "cuda" => Ok(Device::Cuda(0)),
            _ => s
                .strip_prefix("cuda:")
                .and_then(|n| n.parse().ok())
                .map(Device::Cuda)
                .ok_or_else(|| PairError::BadInput(format!("device {s:?}: expected cpu, cuda or cuda:N"))),
        }
    }
}

/// The ONNX Runtime shared library to load: `ORT_DYLIB_PATH`, else the `onnxruntime` wheel.
pub fn runtime_library() -> Result<PathBuf, PairError> {
    if let Some(path) = std::env::var_os("ORT_DYLIB_PATH") {
        let path = PathBuf::from(path);
        return if path.is_file() {
            Ok(path)
        } else {
            Err(PairError::Onnx(format!(
                "ORT_DYLIB_PATH is {} but there is no file there",
                path.display()
            )))
        };
    }
    let script = "import glob, os, onnxruntime as o; \
                  print(sorted(glob.glob(os.path.join(os.path.dirname(o.__file__), 'capi', 'libonnxruntime.so*')))[-1])";
    let found = std::process::Command::new("python3")
        .args(["-c", script])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| PathBuf::from(String::from_utf8_lossy(&o.stdout).trim()))
        .filter(|p| p.is_file());
    found.ok_or_else(|| {
        PairError::Onnx(
            "no ONNX Runtime library found: set ORT_DYLIB_PATH to libonnxruntime.so, or \
             `pip install onnxruntime==1.32.0` (onnxruntime-gpu for CUDA)"
                .into(),
        )
    })
}

/// The process-wide ONNX Runtime environment, loaded on first use.
pub fn environment() -> Result<&'static Environment, PairError> {
    static ENVIRONMENT: OnceLock<Result<Environment, String>> = OnceLock::new();
    ENVIRONMENT
        .get_or_init(|| {
            let library = runtime_library().map_err(|e| e.to_string())?;
            ort::init_from(&library)
                .map_err(|e| format!("loading {}: {e}", library.display()))?
                .with_name("huginn")
                .build()
                .map_err(|e| format!("starting ONNX Runtime from {}: {e}", library.display()))
        })
        .as_ref()
        .map_err(|e| PairError::Onnx(e.clone()))
}

/// Opens a model file on `device`.
pub fn open_session(path: &Path, device: Device) -> Result<Session, PairError> {
    if !path.is_file() {
        return Err(PairError::BadInput(format!("{}: no such model file", path.display())));
    }
    let env = environment()?;
    let fail = |e: ort::Error| PairError::Onnx(format!("{}: {e}", path.display()));
    let mut builder = Session::builder(env).map_err(fail)?;
    if let Device::Cuda(id) = device {
        let cuda = ort::ep::CUDA::default().with_device_id(id).build().error_on_failure();
        builder = builder.with_execution_providers([cuda]).map_err(|e| {
            PairError::Onnx(format!(
                "{}: the CUDA provider (device {id}) is not available: {e}",
                path.display()
            ))
        })?;
    }
    builder.commit_from_file(path).map_err(fail)
}

/// One declared input or output of a model: name, element type and shape (-1 = dynamic).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Port {
    pub name: String,
    pub element: Option<TensorElementType>,
    pub shape: Vec<i64>,
}

impl Port {
    pub fn from_outlet(outlet: &Outlet) -> Self {
        match outlet.dtype() {
            ValueType::Tensor { ty, shape, .. } => Port {
                name: outlet.name().to_string(),
                element: Some(*ty),
                shape: shape.iter().copied().collect(),
            },
            _ => Port {
                name: outlet.name().to_string(),
                element: None,
                shape: Vec::new(),
            },
        }
    }
}

impl std::fmt::Display for Port {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dims: Vec<String> = self
            .shape
            .iter()
            .map(|d| if *d < 0 { "?".to_string() } else { d.to_string() })
            .collect();
        match self.element {
            Some(t) => write!(f, "{} {t} [{}]", self.name, dims.join(",")),
            None => write!(f, "{} (not a tensor)", self.name),
        }
    }
}

/// A model's declared inputs and outputs.
#[derive(Debug, Clone)]
pub struct Signature {
    pub inputs: Vec<Port>,
    pub outputs: Vec<Port>,
}

impl Signature {
    pub fn of(session: &Session) -> Self {
        Self {
            inputs: session.inputs().iter().map(Port::from_outlet).collect(),
            outputs: session.outputs().iter().map(Port::from_outlet).collect(),
        }
    }

    pub fn input(&self, name: &str) -> Option<&Port> {
        self.inputs.iter().find(|p| p.name == name)
    }

    pub fn output(&self, name: &str) -> Option<&Port> {
        self.outputs.iter().find(|p| p.name == name)
    }

    /// Whether the inputs are exactly these names, in any order.
    pub fn has_inputs(&self, names: &[&str]) -> bool {
        self.inputs.len() == names.len() && names.iter().all(|n| self.input(n).is_some())
    }

    pub fn has_outputs(&self, names: &[&str]) -> bool {
        names.iter().all(|n| self.output(n).is_some())
    }
}

impl std::fmt::Display for Signature {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let list = |ports: &[Port]| ports.iter().map(|p| p.to_string()).collect::<Vec<_>>().join(", ");
        write!(f, "inputs ({}) → outputs ({})", list(&self.inputs), list(&self.outputs))
    }
}

/// Checks a port's element type and rank, and any fixed dimension against `expected` (where
/// `expected` has -1 the model may say anything).
pub fn check_port(path: &Path, port: &Port, element: TensorElementType, expected: &[i64]) -> Result<(), PairError> {
    let fits = port.element == Some(element)
        && port.shape.len() == expected.len()
        && port
            .shape
            .iter()
            .zip(expected)
            .all(|(have, want)| *want < 0 || *have < 0 || have == want);
    if fits {
        Ok(())
    } else {
        let want: Vec<String> = expected
            .iter()
            .map(|d| if *d < 0 { "?".to_string() } else { d.to_string() })
            .collect();
        Err(PairError::Signature {
            path: path.display().to_string(),
            problem: format!("{port}: expected {element} [{}]", want.join(",")),
        })
    }
}

/// The one fixed size of dimension `index` of a port, if the model fixes it.
pub fn fixed_dim(port: &Port, index: usize) -> Option<u32> {
    port.shape.get(index).copied().filter(|d| *d > 0).map(|d| d as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_parse() {
        assert_eq!("cpu".parse::<Device>().unwrap(), Device::Cpu);
        assert_eq!("cuda".parse::<Device>().unwrap(), Device::Cuda(0));
        assert_eq!("cuda:2".parse::<Device>().unwrap(), Device::Cuda(2));
        assert!("gpu".parse::<Device>().unwrap_err().to_string().contains("\"gpu\""));
    }
}
