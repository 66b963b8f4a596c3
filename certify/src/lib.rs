//! LMI certification (in progress).
