# Build the firmware for an Arduino Uno (ATmega328P, 16 MHz) with Debian's avr-gcc and the
# Arduino core from arduino-core-avr:   make -C firmware [DRIVER=TB6612|L298N|PWM_DIR] [ENCODER=X4]
# It compiles exactly the sketch folder wmr_firmware/ (the .ino as C++ with Arduino.h, as the
# Arduino IDE does, and the .c beside it), and links the core from an archive, as the IDE does,
# so that only the core objects the sketch uses are linked (the sketch has its own INT0/INT1).
# Also: `make -C firmware test` (host build of the codec + its tests), `make -C firmware fuzz`
# (the C decoder's fuzz driver), `make -C firmware sim` (the simavr harness and plant_replay,
# the harness's C plant on its own).
ARDUINO_DIR ?= /usr/share/arduino/hardware/arduino/avr
CORE := $(ARDUINO_DIR)/cores/arduino
VARIANT := $(ARDUINO_DIR)/variants/standard
SKETCH := wmr_firmware
BUILD := build
DRIVER ?= PWM_DIR
ENCODER ?= X2
BATTERY ?= 0
MCU := atmega328p
F_CPU := 16000000L

CPPFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10819 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR \
  -DWMR_DRIVER=WMR_DRIVER_$(DRIVER) -DWMR_ENCODER=WMR_ENCODER_$(ENCODER) -DWMR_BATTERY=$(BATTERY) \
  -DDECIMAL_DIG=__DECIMAL_DIG__ -I$(CORE) -I$(VARIANT) -I$(SKETCH)
CFLAGS := -Os -std=gnu11 -ffunction-sections -fdata-sections -flto -Wall
CXXFLAGS := -Os -std=gnu++11 -ffunction-sections -fdata-sections -fno-exceptions \
  -fno-threadsafe-statics -flto -Wall
LDFLAGS := -mmcu=$(MCU) -Os -flto -Wl,--gc-sections

SKETCH_C := $(wildcard $(SKETCH)/*.c)
SKETCH_H := $(wildcard $(SKETCH)/*.h)
CORE_C := wiring.c wiring_digital.c wiring_analog.c WInterrupts.c hooks.c
CORE_CXX := HardwareSerial.cpp HardwareSerial0.cpp Print.cpp main.cpp abi.cpp new.cpp
CORE_OBJECTS := $(addprefix $(BUILD)/core/,$(CORE_C:.c=.o) $(CORE_CXX:.cpp=.o))
SKETCH_OBJECTS := $(BUILD)/$(SKETCH).ino.o $(patsubst $(SKETCH)/%.c,$(BUILD)/%.o,$(SKETCH_C))

all: $(BUILD)/$(SKETCH).hex size

$(BUILD)/core/%.o: $(CORE)/%.c | $(BUILD)/core
	avr-gcc $(CPPFLAGS) $(CFLAGS) -c $< -o $@
$(BUILD)/core/%.o: $(CORE)/%.cpp | $(BUILD)/core
	avr-g++ $(CPPFLAGS) $(CXXFLAGS) -c $< -o $@
$(BUILD)/core.a: $(CORE_OBJECTS)
	rm -f $@ && avr-gcc-ar rcs $@ $^
$(BUILD)/%.o: $(SKETCH)/%.c $(SKETCH_H) | $(BUILD)
	avr-gcc $(CPPFLAGS) $(CFLAGS) -c $< -o $@
$(BUILD)/$(SKETCH).ino.o: $(SKETCH)/$(SKETCH).ino $(SKETCH_H) | $(BUILD)
	avr-g++ $(CPPFLAGS) $(CXXFLAGS) -x c++ -include Arduino.h -c $< -o $@
$(BUILD)/$(SKETCH).elf: $(SKETCH_OBJECTS) $(BUILD)/core.a
	avr-gcc $(LDFLAGS) $(SKETCH_OBJECTS) $(BUILD)/core.a -o $@
$(BUILD)/$(SKETCH).hex: $(BUILD)/$(SKETCH).elf
	avr-objcopy -O ihex -R .eeprom $< $@

# Flash = .text + .data; static RAM = .data + .bss + .noinit (the stack comes on top: the
# harness measures its peak, docs/BENCHMARKS.md).
size: $(BUILD)/$(SKETCH).elf
	@avr-size -A $< | awk '/^\.text/{t=$$2} /^\.data/{d=$$2} /^\.bss/{b=$$2} /^\.noinit/{n=$$2} \
	  END{printf "flash: %d bytes (of 32256)\nram: %d bytes static (of 2048)\n", t+d, d+b+n}'

$(BUILD) $(BUILD)/core $(BUILD)/host:
	mkdir -p $@

HOST_CFLAGS := -std=c99 -O2 -Wall -Wextra -Werror -I$(SKETCH)
test: $(BUILD)/host/test_protocol
	$(BUILD)/host/test_protocol protocol_vectors.txt
$(BUILD)/host/test_protocol: test/test_protocol.c $(SKETCH)/protocol.c $(SKETCH)/protocol.h | $(BUILD)/host
	gcc $(HOST_CFLAGS) -fsanitize=address,undefined test/test_protocol.c $(SKETCH)/protocol.c -o $@

fuzz: $(BUILD)/host/fuzz_decoder
$(BUILD)/host/fuzz_decoder: test/fuzz_decoder.c $(SKETCH)/protocol.c $(SKETCH)/protocol.h | $(BUILD)/host
	gcc $(HOST_CFLAGS) test/fuzz_decoder.c $(SKETCH)/protocol.c -o $@

sim: $(BUILD)/host/wmr_harness $(BUILD)/host/plant_replay
$(BUILD)/host/wmr_harness: sim/harness.c sim/plant.c sim/plant.h | $(BUILD)/host
	gcc -std=gnu11 -O2 -Wall -Wextra sim/harness.c sim/plant.c -o $@ \
	  $$(pkg-config --cflags --libs simavr) -lelf -lutil -lm -lpthread
$(BUILD)/host/plant_replay: sim/plant_replay.c sim/plant.c sim/plant.h | $(BUILD)/host
	gcc -std=gnu11 -O2 -Wall -Wextra sim/plant_replay.c sim/plant.c -o $@ -lm

clean:
	rm -rf $(BUILD)

.PHONY: all size test fuzz sim clean
