"""Hardware in the loop: device emulators that speak the real wire protocols to the real drivers."""
