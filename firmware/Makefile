# Build the firmware for an Arduino Uno (ATmega328P, 16 MHz) with Debian's avr-gcc and the
# Arduino core from arduino-core-avr:   make -C firmware [DRIVER=L298N]
# Also: `make -C firmware test` (host build of the codec + its tests), `make -C firmware sim`
# (the simavr harness).
ARDUINO_DIR ?= /usr/share/arduino/hardware/arduino/avr
CORE := $(ARDUINO_DIR)/cores/arduino
VARIANT := $(ARDUINO_DIR)/variants/standard
BUILD := build
DRIVER ?= TB6612
MCU := atmega328p
F_CPU := 16000000L

CPPFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10819 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR \
  -DWMR_DRIVER=WMR_DRIVER_$(DRIVER) -DDECIMAL_DIG=__DECIMAL_DIG__ -I$(CORE) -I$(VARIANT) -I.
CFLAGS := -Os -std=gnu11 -ffunction-sections -fdata-sections -flto -Wall
CXXFLAGS := -Os -std=gnu++11 -ffunction-sections -fdata-sections -fno-exceptions \
  -fno-threadsafe-statics -flto -Wall
LDFLAGS := -mmcu=$(MCU) -Os -flto -Wl,--gc-sections

CORE_C := wiring.c wiring_digital.c wiring_analog.c WInterrupts.c hooks.c
CORE_CXX := HardwareSerial.cpp HardwareSerial0.cpp Print.cpp main.cpp abi.cpp new.cpp
OBJECTS := $(BUILD)/wmr_firmware.o $(BUILD)/protocol.o \
  $(addprefix $(BUILD)/core/,$(CORE_C:.c=.o) $(CORE_CXX:.cpp=.o))

all: $(BUILD)/wmr_firmware.hex size

$(BUILD)/core/%.o: $(CORE)/%.c | $(BUILD)/core
	avr-gcc $(CPPFLAGS) $(CFLAGS) -c $< -o $@
$(BUILD)/core/%.o: $(CORE)/%.cpp | $(BUILD)/core
	avr-g++ $(CPPFLAGS) $(CXXFLAGS) -c $< -o $@
$(BUILD)/protocol.o: protocol.c protocol.h | $(BUILD)
	avr-gcc $(CPPFLAGS) $(CFLAGS) -c $< -o $@
$(BUILD)/wmr_firmware.o: wmr_firmware.cpp protocol.h config.h | $(BUILD)
	avr-g++ $(CPPFLAGS) $(CXXFLAGS) -c $< -o $@
$(BUILD)/wmr_firmware.elf: $(OBJECTS)
	avr-gcc $(LDFLAGS) $^ -o $@
$(BUILD)/wmr_firmware.hex: $(BUILD)/wmr_firmware.elf
	avr-objcopy -O ihex -R .eeprom $< $@

# Flash = .text + .data; RAM = .data + .bss (the stack comes on top).
size: $(BUILD)/wmr_firmware.elf
	@avr-size -A $< | awk '/^\.text/{t=$$2} /^\.data/{d=$$2} /^\.bss/{b=$$2} \
	  END{printf "flash: %d bytes (of 32256)\nram: %d bytes static (of 2048)\n", t+d, d+b}'

$(BUILD) $(BUILD)/core $(BUILD)/host:
	mkdir -p $@

test: $(BUILD)/host/test_protocol
	$(BUILD)/host/test_protocol protocol_vectors.txt
$(BUILD)/host/test_protocol: test/test_protocol.c protocol.c protocol.h | $(BUILD)/host
	gcc -std=c99 -O2 -Wall -Wextra -Werror -fsanitize=address,undefined test/test_protocol.c \
	  protocol.c -o $@

sim: $(BUILD)/host/wmr_harness
$(BUILD)/host/wmr_harness: sim/harness.c | $(BUILD)/host
	gcc -std=gnu11 -O2 -Wall -Wextra $< -o $@ $$(pkg-config --cflags --libs simavr) -lelf -lutil \
	  -lm -lpthread

clean:
	rm -rf $(BUILD)

.PHONY: all size test sim clean
