"""The one place where label classes and their colours are named (RGB, 0-255)."""

ZENITH = (66, 135, 245)  # lines converging to the zenith VP
HORIZONTAL_1 = (245, 130, 48)  # lines of the first pseudo horizontal VP
HORIZONTAL_2 = (60, 200, 90)  # lines of the second pseudo horizontal VP
HORIZONTAL = (245, 190, 40)  # horizontal-positive lines not assigned to one VP
NEGATIVE = (150, 150, 150)  # negative for both classifiers
IGNORED = (230, 60, 200)  # inside the ignore band of a classifier
HORIZON = (255, 40, 40)
ZENITH_DIRECTION = (40, 220, 255)

# the camera viewer (apps/camera_viewer.py): one colour per camera, the legend names them
GROUND_TRUTH = (40, 200, 100)  # the true camera: pose, up vector, horizon, zenith ray
PREDICTION = (250, 125, 30)  # the predicted (or slider) camera
HORIZON_PLANE = (110, 160, 235)  # the translucent horizon disc at camera height
GROUND_GRID = (170, 170, 170)
