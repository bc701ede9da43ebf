# Camera, galvo and GPIO behind small interfaces, each with a real and a simulated backend.
