"""Hardware drivers (pyserial, OpenCV camera), tested against byte-exact emulated devices."""
