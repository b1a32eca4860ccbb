//! RACCT, ACT, ACCT and RACT action-chunking transformer policies with confidence-weighted ensembles, trained and run in Candle (nti). (work in progress).
#![deny(missing_docs)]
