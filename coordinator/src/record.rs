//! MCAP recording of runs (Foxglove well-known schemas, JSON encoding).
