// arenaloc live protocol v1 over serial: a minimal Arduino-style sketch (see live_protocol.md).
// Prints one line per reading: AL1,<kind>,<t_s>,<values...>*HH
// Replace read_gyro / read_accel / read_tof with your board's drivers (e.g. ISM330DHCX, VL53L1X).
// On the computer:  arenaloc live --source "serial:///dev/ttyACM0?baud=115200" --record rec/

#include <Arduino.h>
#include <string.h>

static void send_line(const char *kind, double t_s, const float *v, int n) {
  char line[160];
  int len = snprintf(line, sizeof line, "AL1,%s,%.6f", kind, t_s);
  for (int i = 0; i < n && len < (int)sizeof line - 16; i++)
    len += snprintf(line + len, sizeof line - len, ",%.7g", (double)v[i]);
  unsigned char sum = 0;                       // NMEA-style XOR of everything before '*'
  for (int i = 0; i < len; i++) sum ^= (unsigned char)line[i];
  Serial.print(line);
  Serial.print('*');
  if (sum < 16) Serial.print('0');
  Serial.println(sum, HEX);                    // println ends the line with \r\n: accepted
}

// Stand-ins for the real drivers: raw board axes, SI units.
static bool read_gyro(float v[3]) { v[0] = v[1] = v[2] = 0.0f; return true; }     // rad/s
static bool read_accel(float v[3]) { v[0] = 9.81f; v[1] = v[2] = 0.0f; return true; } // m/s^2
static bool read_tof(int k, float v[4]) { v[0] = 0.5f; v[1] = 0.1f; v[2] = 5.0f; v[3] = 0.0f; return true; }

// The start pose, in the arena frame (docs/live_protocol.md, "The arena frame"): where the robot
// is put down before each run. x, y in metres, yaw in radians counter-clockwise from the arena's
// +x axis. Edit it to your start spot (or run `arenaloc live --init X,Y,YAW_DEG` and ignore it).
static const float START_POSE[3] = {0.0f, -0.9f, -1.5708f};
static bool started = false;                   // set once `arenaloc live` answers AL1,started,...

// Reads what `arenaloc live` sends back; the answer to our pose line is "AL1,started,<t_s>".
static void read_answers() {
  static char buf[64];
  static int n = 0;
  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\n' || n == (int)sizeof buf - 1) {
      buf[n] = '\0';
      if (strncmp(buf, "AL1,started", 11) == 0) started = true;
      n = 0;
    } else if (c != '\r') {
      buf[n++] = c;
    }
  }
}

void setup() {
  Serial.begin(115200);
}

void loop() {
  static uint32_t next_imu_us = 0, next_tof_us = 0;
  static uint64_t clock_us = 0;               // micros() wraps after 71 min: keep a 64-bit count
  static uint32_t last_us = micros();
  uint32_t now = micros();
  clock_us += (uint32_t)(now - last_us);
  last_us = now;
  double t_s = clock_us * 1e-6;               // the board's clock: time of the sample, not of sending
  float v[4];
  // The start pose, every 0.5 s until answered: one sent before `arenaloc live` was ready is not lost.
  static uint32_t next_pose_us = 0;
  read_answers();
  if (!started && (int32_t)(now - next_pose_us) >= 0) {
    next_pose_us = now + 500000;
    send_line("pose", t_s, START_POSE, 3);
  }
  if ((int32_t)(now - next_imu_us) >= 0) {    // ~104 Hz IMU
    next_imu_us = now + 9615;
    if (read_gyro(v)) send_line("gyro", t_s, v, 3);
    if (read_accel(v)) send_line("accel", t_s, v, 3);
  }
  if ((int32_t)(now - next_tof_us) >= 0) {    // ~13 Hz per ToF sensor
    next_tof_us = now + 74000;
    static const char *names[3] = {"tof1", "tof2", "tof3"};
    for (int k = 0; k < 3; k++)
      if (read_tof(k, v)) send_line(names[k], t_s, v, 4);
  }
}
