// The contact law's functions and the dual numbers' operators are always
// inlined: the values' loops vectorise only with Tangential inlined into
// them, and a dual number's arithmetic is a few instructions.
#pragma once

#define JAXWAVE_INLINE inline __attribute__((always_inline))
