//! Exact-length arrays for the file formats. serde's `[T; N]` reads the
//! first N elements and leaves the rest to the deserializer, and the `toml`
//! one ignores them: `position = [1, 2, 3, "junk"]` would pass as a
//! 3-vector. These helpers (`#[serde(deserialize_with = ...)]`) refuse a
//! surplus element as well as a missing one.

use serde::de::{self, Deserialize, Deserializer, IgnoredAny, SeqAccess, Visitor};
use std::fmt;
use std::marker::PhantomData;

/// `[T; N]` that refuses any other length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exact<T, const N: usize>(pub [T; N]);

impl<'de, T: Deserialize<'de>, const N: usize> Deserialize<'de> for Exact<T, N> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V<T, const N: usize>(PhantomData<T>);
        impl<'de, T: Deserialize<'de>, const N: usize> Visitor<'de> for V<T, N> {
            type Value = Exact<T, N>;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(f, "an array of exactly {N} elements")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let mut items = Vec::with_capacity(N);
                while items.len() < N {
                    match seq.next_element::<T>()? {
                        Some(x) => items.push(x),
                        None => return Err(de::Error::invalid_length(items.len(), &self)),
                    }
                }
                // Count (without interpreting) what is left, to say how many.
                let mut n = N;
                while seq.next_element::<IgnoredAny>()?.is_some() {
                    n += 1;
                }
                if n > N {
                    return Err(de::Error::invalid_length(n, &self));
                }
                let arr: [T; N] = items
                    .try_into()
                    .map_err(|_| de::Error::invalid_length(0, &self))?;
                Ok(Exact(arr))
            }
        }
        d.deserialize_seq(V::<T, N>(PhantomData))
    }
}

/// `[T; N]`, exactly N elements.
pub fn array<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    Exact::<T, N>::deserialize(d).map(|e| e.0)
}

/// `Option<[T; N]>`, exactly N elements when present (use with `default`).
pub fn opt_array<'de, D, T, const N: usize>(d: D) -> Result<Option<[T; N]>, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    Option::<Exact<T, N>>::deserialize(d).map(|o| o.map(|e| e.0))
}

/// `Vec<[T; N]>`, every element exactly N long.
pub fn vec_of_arrays<'de, D, T, const N: usize>(d: D) -> Result<Vec<[T; N]>, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    Vec::<Exact<T, N>>::deserialize(d).map(|v| v.into_iter().map(|e| e.0).collect())
}

/// `Option<Vec<[T; N]>>` (use with `default`).
pub fn opt_vec_of_arrays<'de, D, T, const N: usize>(d: D) -> Result<Option<Vec<[T; N]>>, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    Option::<Vec<Exact<T, N>>>::deserialize(d)
        .map(|o| o.map(|v| v.into_iter().map(|e| e.0).collect()))
}

/// `[[T; N]; M]`, every length exact (a full 3×3 matrix).
pub fn matrix<'de, D, T, const M: usize, const N: usize>(d: D) -> Result<[[T; N]; M], D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    Exact::<Exact<T, N>, M>::deserialize(d).map(|rows| rows.0.map(|r| r.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize, Debug)]
    struct P {
        #[serde(deserialize_with = "array")]
        p: [f64; 3],
    }

    #[test]
    fn surplus_and_missing_elements_are_refused() {
        assert_eq!(
            toml::from_str::<P>("p = [1.0, 2.0, 3.0]").unwrap().p,
            [1.0, 2.0, 3.0]
        );
        let e = toml::from_str::<P>("p = [1.0, 2.0, 3.0, 99.0, \"junk\", true]").unwrap_err();
        assert!(e.message().contains("invalid length 6"), "{e}");
        let e = toml::from_str::<P>("p = [1.0, 2.0]").unwrap_err();
        assert!(e.message().contains("invalid length 2"), "{e}");
    }
}
