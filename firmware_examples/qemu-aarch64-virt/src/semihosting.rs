//! Arm semihosting (`hlt #0xf000` on AArch64): console output and exit status.

use core::fmt;

const SYS_WRITE0: u64 = 0x04;
const SYS_EXIT: u64 = 0x18;
const ADP_STOPPED_APPLICATION_EXIT: u64 = 0x20026;

/// One semihosting call: operation in x0, parameter block address in x1.
fn call(op: u64, arg: u64) -> u64 {
    let ret: u64;
    // SAFETY: the semihosting trap reads at most the parameter block at `arg`,
    // which the callers keep alive for the call; it writes only x0.
    unsafe { core::arch::asm!("hlt #0xf000", inout("x0") op => ret, in("x1") arg, options(nostack)) };
    ret
}

/// Write a NUL-terminated string.
pub fn write(s: &str) {
    if s.as_bytes().last() == Some(&0) {
        call(SYS_WRITE0, s.as_ptr() as u64);
    }
}

/// Terminate QEMU with `code` as its exit status.
pub fn exit(code: u32) -> ! {
    let block = [ADP_STOPPED_APPLICATION_EXIT, code as u64];
    call(SYS_EXIT, block.as_ptr() as u64);
    loop {
        core::hint::spin_loop();
    }
}

/// A line buffer for `write!`, printed with [`Line::flush`].
pub struct Line(heapless::String<256>);

impl Line {
    /// An empty line.
    pub fn new() -> Self {
        Line(heapless::String::new())
    }

    /// Print and clear.
    pub fn flush(&mut self) {
        if self.0.push('\0').is_err() {
            self.0.clear();
            let _ = self.0.push_str("(line too long)\n\0");
        }
        write(&self.0);
        self.0.clear();
    }
}

impl fmt::Write for Line {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        // Leave room for the terminating NUL.
        if self.0.len() + s.len() < 255 {
            self.0.push_str(s).map_err(|_| fmt::Error)
        } else {
            Err(fmt::Error)
        }
    }
}
