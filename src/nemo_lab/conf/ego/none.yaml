# No ego-motion stream (Table II rows without an ego prior).
stream: none
