"""Pure controller core: types, parameters, frames, ADRC, PID, mixer, metrics.

numpy and the standard library only: no I/O, no clock, no global randomness. Importing this
package must not import jsbsim, pymavlink or torch (tested).
"""
