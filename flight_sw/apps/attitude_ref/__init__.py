from bus._accel import extend_path

extend_path(__path__, __name__)  # the compiled hot path, when built and fresh (bus/_accel.py)
