/* plant_replay: step the C plant through a duty profile, for the test that holds it to
 * wmr_sim/plant.py.  Usage: plant_replay PARAMS_FILE < profile
 * PARAMS_FILE: "name value" lines (ROS names: robot.mass, motor.resistance, ...), and
 * "start x y theta", "max_substep s". Profile: "dt u_right u_left coast_right coast_left"
 * lines. Output: the state after each step, "x y theta v w distance" with %.17g. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "plant.h"

int main(int argc, char **argv) {
  if (argc != 2) {
    fprintf(stderr, "usage: %s PARAMS_FILE < profile\n", argv[0]);
    return 2;
  }
  plant_params_t params;
  plant_default_params(&params);
  double start[3] = {0, 0, 0}, max_substep = 1e-3;
  FILE *file = fopen(argv[1], "r");
  if (!file) {
    perror(argv[1]);
    return 2;
  }
  char name[64];
  double value;
  while (fscanf(file, "%63s", name) == 1) {
    if (strcmp(name, "start") == 0) {
      if (fscanf(file, "%lf %lf %lf", &start[0], &start[1], &start[2]) != 3) return 2;
    } else if (fscanf(file, "%lf", &value) != 1) {
      return 2;
    } else if (strcmp(name, "max_substep") == 0) {
      max_substep = value;
    } else if (!plant_set_param(&params, name, value)) {
      fprintf(stderr, "plant_replay: unknown parameter %s\n", name);
      return 2;
    }
  }
  fclose(file);
  plant_t plant;
  plant_init(&plant, &params, start[0], start[1], start[2], max_substep);
  double dt, u_right, u_left;
  int coast_right, coast_left;
  while (scanf("%lf %lf %lf %d %d", &dt, &u_right, &u_left, &coast_right, &coast_left) == 5) {
    plant_step(&plant, dt, u_right, u_left, coast_right, coast_left);
    printf("%.17g %.17g %.17g %.17g %.17g %.17g\n", plant.x[0], plant.x[1], plant.x[2],
           plant.x[3], plant.x[4], plant.x[5]);
  }
  return 0;
}
