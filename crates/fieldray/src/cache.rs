//! A derived value that knows what it was built from: rebuilt exactly when
//! its key changes, with a count of builds (so callers and tests can see
//! that a change rebuilt only what depends on it).

use crate::Result;

#[derive(Debug)]
pub struct Keyed<K, V> {
    entry: Option<(K, V)>,
    builds: u64,
}

impl<K, V> Default for Keyed<K, V> {
    fn default() -> Self {
        Self {
            entry: None,
            builds: 0,
        }
    }
}

impl<K: PartialEq, V> Keyed<K, V> {
    /// The value for `key`, built by `build` unless the last one was built
    /// from an equal key.
    pub fn get_or_build(&mut self, key: K, build: impl FnOnce() -> Result<V>) -> Result<&V> {
        if !matches!(&self.entry, Some((k, _)) if *k == key) {
            // Drop the old value first: large caches are not held twice.
            self.entry = None;
            let value = build()?;
            self.builds += 1;
            return Ok(&self.entry.insert((key, value)).1);
        }
        match &self.entry {
            Some((_, v)) => Ok(v),
            // (The key matched an entry above; NLL cannot see it there.)
            None => unreachable!("an entry with an equal key"),
        }
    }

    /// The last value built, whatever its key (for inspection).
    pub fn peek(&self) -> Option<&V> {
        self.entry.as_ref().map(|(_, v)| v)
    }

    /// How many times a value was built.
    pub fn builds(&self) -> u64 {
        self.builds
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rebuilds_exactly_when_the_key_changes() {
        let mut c: Keyed<(u32, f32), String> = Keyed::default();
        let mut calls = 0;
        for key in [(1, 0.5), (1, 0.5), (2, 0.5), (2, 0.25), (2, 0.25)] {
            let v = c
                .get_or_build(key, || {
                    calls += 1;
                    Ok(format!("{key:?}"))
                })
                .unwrap()
                .clone();
            assert_eq!(v, format!("{key:?}"));
        }
        assert_eq!((calls, c.builds()), (3, 3));
        // A failed build leaves nothing behind and counts nothing.
        assert_eq!(
            c.get_or_build((3, 0.0), || Err(crate::Error::Interrupted))
                .err(),
            Some(crate::Error::Interrupted)
        );
        assert_eq!(c.builds(), 3);
        assert_eq!(c.get_or_build((3, 0.0), || Ok("x".into())).unwrap(), "x");
    }
}
