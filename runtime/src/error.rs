//! The one error type of the runtime.

/// Why a kernel or an arena view refused to run.
///
/// Generated code checks every length at compile time, so with a module
/// generated for this runtime version none of these can occur; they exist so
/// that a mismatched call is reported instead of panicking.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Error {
    /// Slice lengths do not match the kernel parameters.
    Shape {
        /// The kernel that refused the call.
        kernel: &'static str,
    },
    /// A view of the arena or weight blob is out of bounds, overlaps a
    /// mutable view, or is misaligned for its element type.
    View {
        /// Byte offset of the requested view.
        offset: usize,
        /// Byte length of the requested view.
        len: usize,
    },
}

impl core::fmt::Display for Error {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Error::Shape { kernel } => {
                write!(f, "{kernel}: slice lengths do not match the parameters")
            }
            Error::View { offset, len } => {
                write!(f, "invalid view of {len} bytes at offset {offset} (bounds, overlap or alignment)")
            }
        }
    }
}

/// `Ok(())` when `ok`, else a shape error for `kernel`.
#[inline]
pub(crate) fn ensure(ok: bool, kernel: &'static str) -> Result<(), Error> {
    if ok {
        Ok(())
    } else {
        Err(Error::Shape { kernel })
    }
}
