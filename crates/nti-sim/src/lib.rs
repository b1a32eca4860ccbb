//! A physics phantom of the nasal airway with an elastic tube, force sensors, a rendered camera and scripted operators: the hardware-free default of nti. (work in progress).
#![deny(missing_docs)]
