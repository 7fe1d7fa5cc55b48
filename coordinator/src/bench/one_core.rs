//! The peers' comparison on one core: the calling thread pinned to the CPU
//! it runs on, so that the peer script it starts (which inherits the mask)
//! and visync's edge-step take their turns on the same core. Left free,
//! the two processes can land on different vCPUs, which on this VM run at
//! different speeds (BENCHMARKS.md sessions 19 and 22): the ratio then
//! carries the cores' difference, 0.9× of the pinned one in session 22's
//! rounds. Timing only: no result depends on it.

/// The calling thread pinned to one CPU until dropped (its mask restored).
pub struct OneCore {
    #[cfg(target_os = "linux")]
    saved: Option<libc::cpu_set_t>,
    /// The CPU, or `None` where the thread could not be pinned (not Linux,
    /// or the system refused): then the processes run where they fall.
    pub cpu: Option<usize>,
}

impl OneCore {
    /// Pin the calling thread to the CPU it runs on now.
    pub fn pin() -> OneCore {
        #[cfg(target_os = "linux")]
        {
            let size = std::mem::size_of::<libc::cpu_set_t>();
            // SAFETY: `cpu_set_t` is plain bits (all zeros: the empty set);
            // the calls get its size, and pid 0 is the calling thread.
            unsafe {
                let mut saved: libc::cpu_set_t = std::mem::zeroed();
                if libc::sched_getaffinity(0, size, &mut saved) != 0 {
                    return OneCore::free();
                }
                let Ok(cpu) = usize::try_from(libc::sched_getcpu()) else {
                    return OneCore::free();
                };
                let mut one: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(cpu, &mut one);
                if libc::sched_setaffinity(0, size, &one) != 0 {
                    return OneCore::free();
                }
                OneCore {
                    saved: Some(saved),
                    cpu: Some(cpu),
                }
            }
        }
        #[cfg(not(target_os = "linux"))]
        OneCore::free()
    }

    fn free() -> OneCore {
        OneCore {
            #[cfg(target_os = "linux")]
            saved: None,
            cpu: None,
        }
    }

    /// How the peers' line says where the turns ran.
    pub fn describe(&self) -> String {
        match self.cpu {
            Some(c) => format!("visync and the peers on CPU {c}"),
            None => "visync and the peers not pinned to one CPU".into(),
        }
    }
}

impl Drop for OneCore {
    fn drop(&mut self) {
        #[cfg(target_os = "linux")]
        if let Some(saved) = &self.saved {
            // SAFETY: as in `pin`; `saved` is the mask read there.
            unsafe {
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), saved);
            }
        }
    }
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::OneCore;

    /// The CPUs the calling thread may run on.
    fn allowed() -> Vec<usize> {
        let size = std::mem::size_of::<libc::cpu_set_t>();
        // SAFETY: as in `OneCore::pin`.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            assert_eq!(libc::sched_getaffinity(0, size, &mut set), 0);
            (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| libc::CPU_ISSET(c, &set))
                .collect()
        }
    }

    #[test]
    fn pins_the_thread_and_its_children_then_restores_its_mask() {
        // In a thread of its own: the test harness's threads keep theirs.
        std::thread::spawn(|| {
            let before = allowed();
            let pinned = OneCore::pin();
            let cpu = pinned.cpu.expect("Linux pins a thread to its CPU");
            assert_eq!(allowed(), vec![cpu]);
            // A process started now inherits the one CPU.
            let out = std::process::Command::new("sh")
                .args(["-c", "grep Cpus_allowed_list /proc/self/status"])
                .output()
                .expect("sh runs");
            let list = String::from_utf8_lossy(&out.stdout);
            assert_eq!(
                list.split_whitespace().last(),
                Some(cpu.to_string().as_str()),
                "{list}"
            );
            drop(pinned);
            assert_eq!(allowed(), before);
        })
        .join()
        .unwrap();
    }
}
